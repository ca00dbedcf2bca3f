"""How the console scripts meet bad input: one line on stderr, exit code 2, nothing written.

:func:`hydra_command` runs a Hydra entry point in three steps:

1. **Compose first.** The config is composed from the command line with Hydra's compose API before
   Hydra runs the job, so an unknown key, a malformed override or a missing config group is one line
   (``violin-train-a: error: ...``) instead of Hydra's multi-line report.
2. **Validate first.** The command's check (:mod:`violin_lightning.validate`) runs on that config,
   before any heavy work.
3. **Run.** Hydra runs the job as usual (run dirs, ``--cfg``, ``--help``, multirun). An
   :class:`~violin_lightning.errors.InputError` the job raises (one found only after loading, such as
   an M whose window does not match the data) is also one line and exit 2.

Steps 1 and 2 are skipped for Hydra's own flags (``--help``, ``--cfg``, ``--info``, ...) and for
multirun, where each job validates itself and a bad job fails alone, as a sweeper expects.
"""

from __future__ import annotations

import sys
from collections.abc import Callable

from omegaconf import DictConfig

from violin_lightning.errors import InputError

#: Hydra flags after which the command line is not a plain run.
_HYDRA_FLAGS = ("-h", "--help", "--hydra-help", "--version", "-c", "--cfg", "--info", "-i", "--shell-completion", "-sc",
                "-m", "--multirun", "-cp", "--config-path", "-cn", "--config-name", "-cd", "--config-dir",
                "--experimental-rerun", "-p", "--package", "--resolve")  # fmt: skip


def say_error(prog: str, err: BaseException) -> None:
    """``prog: error: <message>`` on stderr, on one line."""
    msg = " ".join(str(err).split())
    print(f"{prog}: error: {msg}", file=sys.stderr, flush=True)


def _hydra_message(err: BaseException) -> str:
    """One line from a Hydra/OmegaConf composition error and its cause."""
    lines = [ln.strip() for ln in str(err).splitlines() if ln.strip()]
    cause = err.__cause__ or err.__context__
    if cause is not None:
        first = next((ln.strip() for ln in str(cause).splitlines() if ln.strip()), "")
        if first and first not in lines:
            lines.insert(1, f"({first})")
    return " ".join(ln for ln in lines if not ln.startswith(("full_key:", "object_type=", "Set the environment")))


def compose_command_line(config_name: str, argv: list[str]) -> DictConfig:
    """The config a plain run of ``argv`` would get (``paths.output_dir`` set to ``.`` unless given, so
    that nothing depends on Hydra's run dir). Raises :class:`InputError` for composition errors."""
    from hydra import compose, initialize_config_dir
    from hydra.core.global_hydra import GlobalHydra

    from violin_lightning.config import CONFIG_PATH

    overrides = list(argv)
    if not any(o.split("=", 1)[0].lstrip("+~") == "paths.output_dir" for o in overrides):
        overrides.append("paths.output_dir=.")
    GlobalHydra.instance().clear()
    try:
        with initialize_config_dir(config_dir=CONFIG_PATH, version_base="1.3"):
            return compose(config_name, overrides=overrides)
    except Exception as err:  # Hydra's and OmegaConf's many error types
        raise InputError(_hydra_message(err)) from None
    finally:
        GlobalHydra.instance().clear()


def checked(check: Callable[[DictConfig], None], cfg: DictConfig) -> None:
    """``check(cfg)``, with a value left missing (``???``) reported as the option to give."""
    from omegaconf.errors import MissingMandatoryValue

    try:
        check(cfg)
    except MissingMandatoryValue as err:
        raise InputError(f"{err.full_key}=... is required (it has no value)") from None


def hydra_command(prog: str, config_name: str, check: Callable[[DictConfig], None], hydra_main: Callable[[], None],
                  argv: list[str] | None = None) -> None:  # fmt: skip
    """Run ``hydra_main`` (a ``@hydra.main`` function) for ``prog`` with the compose-and-validate steps
    of the module docstring; bad input exits 2 with one line."""
    args = sys.argv[1:] if argv is None else argv
    try:
        if not any(a.split("=", 1)[0] in _HYDRA_FLAGS for a in args):
            checked(check, compose_command_line(config_name, args))
        hydra_main()
    except InputError as err:
        say_error(prog, err)
        raise SystemExit(2) from None


def single_run() -> bool:
    """True when Hydra runs one job (not a multirun), where bad input ends the command."""
    from hydra.core.hydra_config import HydraConfig
    from hydra.types import RunMode

    try:
        return HydraConfig.get().mode != RunMode.MULTIRUN
    except ValueError:  # Hydra is not running (called in-process)
        return True


def run_one_output(prog: str, cfg: DictConfig, run: Callable[[DictConfig], object], what: str) -> None:
    """``run(cfg)`` for a command that writes one output (``cfg.out``) atomically, under SIGTERM handling: bad input
    is one line and exit 2; SIGTERM is one line saying that ``cfg.out`` was not written (``what``: its partial file
    or folder was removed on the way out) and exit 143."""
    from violin_lightning import faults
    from violin_lightning.errors import Terminated

    try:
        with faults.sigterm_raises():  # the partial output is removed on the way out
            run(cfg)
    except InputError as err:
        say_error(prog, err)
        raise SystemExit(2) from None
    except Terminated as err:
        say_error(prog, f"{err}; {cfg.out} was not written (its partial {what} was removed)")
        raise SystemExit(faults.EXIT_SIGTERM) from None
