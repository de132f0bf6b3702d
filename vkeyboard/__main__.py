import sys

from .cli import main

if __name__ == "__main__":     # a worker process (multiprocessing's spawn) imports this too
    sys.exit(main())
