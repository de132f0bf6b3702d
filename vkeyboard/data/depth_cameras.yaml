# USB depth cameras vkeyboard knows, by vendor:product id (4 lowercase hex digits, quoted:
# unquoted, YAML would read 0600 as the octal number 384). `vkeyboard devices` matches the
# connected USB devices against this table; `vkeyboard devices --udev-rules` turns it into
# the udev rule that lets the logged-in user open them.
#
# backend: openni2 (OpenNI2 + its PS1080 driver; Debian: libopenni2-0) or realsense
# (librealsense through pyrealsense2).
#
# Where each id comes from:
#   [rs]   librealsense: src/ds/ds-private.h (RS415_PID 0x0ad3, RS435_RGB_PID 0x0b07,
#          RS435I_PID 0x0b3a, RS405_PID 0x0b5b, RS455_PID 0x0b5c), src/ivcam/sr300.h
#          (SR300_PID 0x0aa5, SR300v2_PID 0x0b48 = SR305), config/99-realsense-libusb.rules.
#   [oni]  OpenNI2's primesense-usb.rules, as Debian ships it in libopenni2-0
#          (/lib/udev/rules.d/60-libopenni2-0.rules): 1d27 0600 0601 0609, 045e 02ae 02bf.
#          Model names per id as commonly reported by lsusb (1d27:0601 "ASUS" = Xtion PRO LIVE).
#   [fn]   libfreenect: src/freenect_internal.h (PID_NUI_CAMERA 0x02ae, PID_K4W_CAMERA 0x02bf).
#   [ob]   Orbbec: 56-orbbec-usb.rules in orbbec/ros_astra_camera (0401 astra, 0402 astra_s,
#          0403 astra_pro, 0404 astra_mini, 0407 astra_mini_s).
cameras:
  # Intel RealSense: SR300/SR305 are coded (structured) light, the D400 series active stereo.
  - {vendor: "8086", product: "0aa5", name: "Intel RealSense SR300", backend: realsense}   # [rs]
  - {vendor: "8086", product: "0b48", name: "Intel RealSense SR305", backend: realsense}   # [rs]
  - {vendor: "8086", product: "0ad3", name: "Intel RealSense D415", backend: realsense}    # [rs]
  - {vendor: "8086", product: "0b07", name: "Intel RealSense D435", backend: realsense}    # [rs]
  - {vendor: "8086", product: "0b3a", name: "Intel RealSense D435i", backend: realsense}   # [rs]
  - {vendor: "8086", product: "0b5b", name: "Intel RealSense D405", backend: realsense}    # [rs]
  - {vendor: "8086", product: "0b5c", name: "Intel RealSense D455", backend: realsense}    # [rs]
  # PrimeSense PS1080 structured light (also sold as Asus Xtion).
  - {vendor: "1d27", product: "0600", name: "PrimeSense Carmine 1.08 / Asus Xtion PRO", backend: openni2}  # [oni]
  - {vendor: "1d27", product: "0601", name: "Asus Xtion PRO LIVE", backend: openni2}      # [oni]
  - {vendor: "1d27", product: "0609", name: "PrimeSense Carmine 1.09", backend: openni2}  # [oni]
  # Microsoft Kinect v1 (PrimeSense inside): the camera interface of the composite device.
  # OpenNI2 needs libfreenect's OpenNI2 driver (libFreenectDriver) for it.
  - {vendor: "045e", product: "02ae", name: "Microsoft Kinect for Xbox 360 (camera)", backend: openni2}  # [oni] [fn]
  - {vendor: "045e", product: "02bf", name: "Microsoft Kinect for Windows (camera)", backend: openni2}    # [oni] [fn]
  # Orbbec Astra structured light: OpenNI2 with Orbbec's driver build.
  - {vendor: "2bc5", product: "0401", name: "Orbbec Astra", backend: openni2}             # [ob]
  - {vendor: "2bc5", product: "0402", name: "Orbbec Astra S", backend: openni2}           # [ob]
  - {vendor: "2bc5", product: "0403", name: "Orbbec Astra Pro", backend: openni2}         # [ob]
  - {vendor: "2bc5", product: "0404", name: "Orbbec Astra Mini", backend: openni2}        # [ob]
  - {vendor: "2bc5", product: "0407", name: "Orbbec Astra Mini S", backend: openni2}      # [ob]
