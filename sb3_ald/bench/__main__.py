"""``python -m sb3_ald.bench``: the benchmark harness's command line (:mod:`sb3_ald.bench.cli`)."""

from sb3_ald.bench.cli import main

if __name__ == "__main__":
    main()
