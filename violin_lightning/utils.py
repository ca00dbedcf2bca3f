"""Small helpers shared by the entry points: config printing, instantiation, stable links."""

from __future__ import annotations

import contextlib
import functools
import logging
import os
from collections.abc import Callable
from pathlib import Path

from omegaconf import DictConfig, OmegaConf

log = logging.getLogger("violin_lightning")

#: Order in which the config tree is printed.
PRINT_ORDER = ("task_name", "data", "model", "callbacks", "logger", "trainer", "paths")


def print_config_tree(cfg: DictConfig, save_to: Path | None = None, resolve: bool = True) -> None:
    """Print the config as a rich tree and optionally save the resolved YAML."""
    import rich
    import rich.syntax
    import rich.tree

    tree = rich.tree.Tree("CONFIG", style="dim", guide_style="dim")
    keys = [k for k in PRINT_ORDER if k in cfg] + [k for k in cfg if k not in PRINT_ORDER]
    for key in keys:
        branch = tree.add(str(key), style="bold", guide_style="dim")
        node = cfg[key]
        text = OmegaConf.to_yaml(node, resolve=resolve) if isinstance(node, DictConfig) else str(node)
        branch.add(rich.syntax.Syntax(text, "yaml"))
    rich.print(tree)
    if save_to is not None:
        save_to.parent.mkdir(parents=True, exist_ok=True)
        save_to.write_text(OmegaConf.to_yaml(cfg, resolve=resolve))


def instantiate_dict(cfg: DictConfig | None) -> list:
    """Instantiate every ``_target_`` node of a mapping (callbacks, loggers), skipping nulls."""
    import hydra

    out = []
    if not cfg:
        return out
    for _, node in cfg.items():
        if isinstance(node, DictConfig) and "_target_" in node:
            out.append(hydra.utils.instantiate(node))
    return out


def task_wrapper(fn: Callable[[DictConfig], dict]) -> Callable[[DictConfig], dict]:
    """Log a failure with the run dir, so that a failed run is always found."""

    @functools.wraps(fn)
    def wrapped(cfg: DictConfig) -> dict:
        out_dir = cfg.paths.get("output_dir") if "paths" in cfg else None
        from violin_lightning.errors import InputError, RunFault

        try:
            return fn(cfg)
        except (InputError, RunFault):  # bad input, or a fault the command reports: one line, no traceback
            raise
        except Exception:
            log.exception("run failed; its output dir is %s", out_dir)
            raise
        finally:
            if out_dir:
                log.info("output dir: %s", out_dir)

    return wrapped


def link_stable(target: Path, link: Path) -> Path:
    """Point ``link`` at ``target`` atomically (a relative symlink, or a copy where links fail)."""
    target, link = Path(target).resolve(), Path(link)
    link.parent.mkdir(parents=True, exist_ok=True)
    tmp = link.with_name(f".{link.name}.tmp")
    if tmp.is_symlink() or tmp.exists():
        tmp.unlink()
    try:
        tmp.symlink_to(os.path.relpath(target, link.parent.resolve()))
    except OSError:
        import shutil

        shutil.copy2(target, tmp)
    os.replace(tmp, link)
    return link


def metric_value(metrics: dict, name: str | None) -> float | None:
    """``metrics[name]`` as a float; None when ``name`` is empty or was not logged (with a warning
    that lists the logged metrics: a sweeper records such a trial as failed)."""
    if not name:
        return None
    if name not in metrics:
        log.warning("optimized_metric %s was not logged by this run; logged: %s", name,
                    ", ".join(sorted(metrics)) or "nothing")
        return None
    v = metrics[name]
    return float(v.item() if hasattr(v, "item") else v)


def hparams_for_logging(cfg: DictConfig) -> dict:
    """The flat, scalar hyperparameters of a run (model, data sizes, seed) for the HParams view."""
    out: dict = {"seed": cfg.get("seed"), "experiment": str(cfg.get("experiment") or "default")}
    for group in ("model", "data"):
        node = cfg.get(group)
        if node is None:
            continue
        for k, v in OmegaConf.to_container(node, resolve=True).items():
            if isinstance(v, (int, float, str, bool)) and not k.startswith("_"):
                out[f"{group}.{k}"] = v
    two = cfg.get("callbacks", {}).get("two_phase") if cfg.get("callbacks") else None
    if two is not None:
        out["two_phase.switch_step"] = int(two.switch_step)
    return out


def check_output_dir(out_dir: Path, overwrite: bool = False) -> None:
    """``out_dir`` can be written by :func:`atomic_output_dir`: it is not a file, and an existing non-empty
    folder is replaced only with ``overwrite``, and never when it is or holds the current folder. An
    :class:`InputError` otherwise (checked before any work, so nothing is computed for nothing)."""
    from violin_lightning.errors import InputError

    out_dir = Path(out_dir)
    if not out_dir.exists():
        return
    if not out_dir.is_dir():
        raise InputError(f"output path {out_dir} exists and is not a folder")
    if any(out_dir.iterdir()):
        if not overwrite:
            raise InputError(f"output folder {out_dir} exists and is not empty; choose another "
                             f"out=... or overwrite=true")
        here, target = Path.cwd().resolve(), out_dir.resolve()
        if here == target or target in here.parents:
            raise InputError(f"output folder {out_dir} holds the current folder ({here}); overwrite=true would replace "
                             "it: choose another out=...")  # fmt: skip


@contextlib.contextmanager
def atomic_output_dir(out_dir: Path, overwrite: bool = False):
    """Write a folder atomically: yields a temporary sibling folder, renamed to ``out_dir`` when the
    block ends without an error and removed when it raises (so a failure never leaves a folder that
    looks complete). An existing non-empty ``out_dir`` is an :class:`InputError` unless ``overwrite``."""
    import shutil
    import tempfile

    from violin_lightning.errors import InputError

    out_dir = Path(out_dir)
    check_output_dir(out_dir, overwrite)
    try:
        out_dir.parent.mkdir(parents=True, exist_ok=True)
        tmp = Path(tempfile.mkdtemp(prefix=f".{out_dir.name}.partial-", dir=out_dir.parent))
    except OSError as err:
        raise InputError(f"output folder {out_dir} cannot be created ({err.strerror or err})") from None
    try:  # from here on the partial folder is removed whatever stops the block, a SIGTERM included
        umask = os.umask(0)
        os.umask(umask)
        os.chmod(tmp, 0o777 & ~umask)  # mkdtemp makes it private; the result is an ordinary folder
        try:
            yield tmp
        except OSError as err:  # a full disk, a folder that vanished: what was written is removed below
            raise InputError(f"writing {out_dir} failed ({err.strerror or err}); nothing was kept") from None
        if out_dir.exists():
            old = out_dir.with_name(f".{out_dir.name}.old-{os.getpid()}")
            os.replace(out_dir, old)
            os.replace(tmp, out_dir)
            shutil.rmtree(old, ignore_errors=True)
        else:
            os.replace(tmp, out_dir)
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        raise


def atomic_write(path: Path, write: Callable[[str], object], keep_suffix: bool = False) -> Path:
    """Write a file atomically: ``write(tmp)`` fills a temporary sibling, renamed to ``path`` when it
    returns and removed when it raises. ``keep_suffix``: the temporary name ends in ``path``'s suffix
    (for writers that insist on it)."""
    import tempfile

    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    suffix = f".tmp{path.suffix}" if keep_suffix else ".tmp"
    fd, tmp = tempfile.mkstemp(prefix=f".{path.stem if keep_suffix else path.name}.", suffix=suffix, dir=path.parent)
    os.close(fd)
    try:
        write(tmp)
        os.replace(tmp, path)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise
    return path
