"""The console commands (pyproject's [project.scripts]): granular-train, granular-evaluate, ...
each run one of the checkout's scripts/*.py (their main()), which stay the one place the
command lines are written. They need the source tree beside the package, as `make` and
`pip install -e .` give."""

from __future__ import annotations

import importlib.util
import sys
from collections.abc import Callable
from pathlib import Path
from typing import Any

SCRIPTS = Path(__file__).resolve().parents[1] / "scripts"


def run_script(name: str, argv: list[str] | None = None) -> Any:
    """Import scripts/<name>.py and return its main(argv) (the exit status)."""
    path = SCRIPTS / f"{name}.py"
    if not path.is_file():
        raise SystemExit(f"granular-env: {path} is missing: the console commands run the source checkout's "
                         "scripts/ (install with `pip install -e .` from a clone)")
    spec = importlib.util.spec_from_file_location(f"granular_env_scripts.{name}", path)
    assert spec is not None and spec.loader is not None
    module = importlib.util.module_from_spec(spec)
    sys.modules[spec.name] = module
    spec.loader.exec_module(module)
    return module.main() if argv is None else module.main(argv)


def command(script: str) -> Callable[[], Any]:
    """The console entry point that runs scripts/<script>.py."""

    def run() -> Any:
        return run_script(script)

    run.__name__ = run.__qualname__ = script
    run.__doc__ = f"Run scripts/{script}.py (its main())."
    return run


train = command("train")
train_rllib = command("train_rllib")
evaluate = command("evaluate")
teleop = command("teleop")
replay = command("replay_dataset")
recover = command("recover")
bc = command("bc")
bench = command("bench")
demo = command("demo")
