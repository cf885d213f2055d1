import sys
import time

from . import core, live, mirrors


def main() -> int:
    start = time.perf_counter()
    core.run()
    live.run()
    mirrors.run()
    print(f"\nbenchmarks done in {time.perf_counter() - start:.0f} s")
    return 0


if __name__ == "__main__":
    sys.exit(main())
