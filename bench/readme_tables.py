"""Write the README's figures tables from demo output: ``python bench/readme_tables.py DIR [DIR …]``.

Each DIR is the output of ``roverbed demo --seed N --out DIR``, the first of seed 1; with several,
the spread cells show median [min, max] over them (:mod:`roverbed.experiments.tables`). The tables
go between their ``<!-- figures:NAME -->`` markers in README.md; the suite's demo run checks them
(``tests/test_install.py``).
"""

import argparse
from pathlib import Path

from roverbed.experiments.tables import check_tables, write_tables

ROOT = Path(__file__).parents[1]


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("demos", nargs="+", help="demo output directories, the first of seed 1")
    ap.add_argument("--readme", default=str(ROOT / "README.md"))
    a = ap.parse_args()
    names = write_tables(a.readme, a.demos)
    print(f"wrote {', '.join(names)} into {a.readme} from {len(a.demos)} demo run(s)")
    problems = check_tables(a.readme, a.demos[0])
    for p in problems:
        print("does not hold:", p)
    return 1 if problems else 0


if __name__ == "__main__":
    raise SystemExit(main())
