"""Save the recordings a killed teleop.py or serve_teleop left unsaved, as their Minari datasets.

    python scripts/recover.py           (granular-recover) save every one whose process is gone
    python scripts/recover.py --list    only say what there is
    python scripts/recover.py --nothing-records   where there are no file locks (Windows): save, as no recorder runs

A recording whose process was killed (SIGKILL, the OOM killer, a power loss) keeps its finished
episodes in the datasets folder (MINARI_DATASETS_PATH, else ~/.minari/datasets), with a journal
naming their dataset (agents/journal.py). This saves each as that dataset, or as its next free
version when the id has been taken since (nothing is replaced, even for an --overwrite
recording), and removes the journal and the temporary files only once the dataset is in place
(a recovery killed before it removed them is finished by the next, which saves nothing twice).
A recording still running is left alone (it holds a lock on its journal; without file locks, as on
Windows, this saves only with --nothing-records, and exits 2 without); the episode in progress is
lost. Folders with episodes that no journal names (a recorder's from before journals, another
program's Minari DataCollector) are listed, "no journal for <folder>: ...", and left as they are;
so is what a kill inside a save left that holds nothing (an empty tmpXXXXXXXX/ or .recording-*/
folder, a journal's unfinished copy), "left over <path>: ...", with the rmdir (or rm) that removes it.
Exit status 0, 1 when a recording could not be saved (it is kept as it was, and named), or 2.
"""

from __future__ import annotations

import argparse
import os
import sys

sys.path.insert(0, os.path.dirname(os.path.dirname(os.path.abspath(__file__))))

PROG = "recover.py"


def parse_args(argv=None) -> argparse.Namespace:
    p = argparse.ArgumentParser(prog=PROG, description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--list", action="store_true", help="say what there is to recover, change nothing")
    p.add_argument("--nothing-records", action="store_true",
                   help="where there are no file locks (Windows): no teleop.py or granular-serve-teleop runs now, so "
                        "every recording found was killed (not needed, and ignored, where there are locks)")
    return p.parse_args(argv)


def main(argv=None) -> int:
    args = parse_args(argv)
    from agents.datasets import datasets_root
    from agents.recovery import NoFileLocks, recover_all

    try:
        found = recover_all(dry_run=args.list, nothing_records=args.nothing_records)
    except (ImportError, NoFileLocks) as err:
        print(f"{PROG}: error: {err}", file=sys.stderr)
        return 2
    for recovery in found:
        print(recovery.line())
    if not found:
        print(f"nothing to recover in {datasets_root()}")
    return 1 if any(r.status == "failed" for r in found) else 0


if __name__ == "__main__":
    sys.exit(main())
