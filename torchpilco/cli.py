"""The ``torchpilco`` command line: run a learning experiment by name.

Usage::

    torchpilco cartpole --seed 3 --iterations 5 --out runs/cp3
    torchpilco cartpole --out runs/cp3 --iterations 8 --resume      # continue a run
    torchpilco compass-gait --out runs/b --branch runs/a/checkpoint_3.pt --propagator particles
    torchpilco pendulum --propagator particles --set num_particles=400 --set horizon=50
    torchpilco compass-gait --preset walk --seed 3 --out runs/walk3   # the settings that walk
    torchpilco list                                                   # the experiments

Each experiment is a plain dataclass configuration and a ``run(config)``
function, registered in :data:`EXPERIMENTS` (name -> ``(config class, run)``, the
run function may be given as ``"module:function"`` so that it is imported only
when used). ``--set key=value`` overrides any field of the configuration (values
are parsed by the field's type: ``true``/``false`` for booleans, ``none`` for
optional fields); the named flags override the fields of the same name. ``--preset
NAME`` starts from a named set of such settings, a configuration class's ``PRESETS``
(name -> field -> value text); ``--set`` and the named flags override it.
"""

from __future__ import annotations

import argparse
import dataclasses
import importlib
import logging
import sys
import types
import typing
from collections.abc import Callable, Sequence
from typing import Any

__all__ = ["EXPERIMENTS", "register", "build_config", "main", "parse_sets", "parse_value"]


def _lazy(target: str) -> Callable[[Any], Any]:
    """A function given as ``"module:name"``, imported when called."""
    module, _, name = target.partition(":")

    def call(config):
        return getattr(importlib.import_module(module), name)(config)

    call.__qualname__ = call.__name__ = name
    call.target = target  # type: ignore[attr-defined]
    return call


def _config_class(target: str) -> Callable[[], type]:
    module, _, name = target.partition(":")
    return lambda: getattr(importlib.import_module(module), name)


#: name -> (config class or a zero-argument function returning it, run function)
EXPERIMENTS: dict[str, tuple[Any, Callable[[Any], Any]]] = {}


def register(name: str, config: type | str, run: Callable[[Any], Any] | str) -> None:
    """Add (or replace) an experiment of the command line.

    Args:
        name: the subcommand.
        config: its dataclass, or ``"module:Class"`` (imported when used).
        run: ``run(config)``, or ``"module:function"`` (imported when used).
    """
    cfg = _config_class(config) if isinstance(config, str) else config
    fn = _lazy(run) if isinstance(run, str) else run
    EXPERIMENTS[name] = (cfg, fn)


register(
    "compass-gait",
    "torchpilco.experiments.compass_gait:CompassGaitConfig",
    "torchpilco.experiments.compass_gait:run",
)
register(
    "cartpole",
    "torchpilco.experiments.cartpole:CartPoleConfig",
    "torchpilco.experiments.cartpole:run",
)
register(
    "pendulum",
    "torchpilco.experiments.pendulum:PendulumConfig",
    "torchpilco.experiments.pendulum:run",
)
register(
    "fig3",
    "torchpilco.experiments.fig3:Fig3Config",
    "torchpilco.experiments.fig3:run",
)
register(
    "biped-model",
    "torchpilco.experiments.biped_model:BipedModelConfig",
    "torchpilco.experiments.biped_model:run",
)
register(
    "biped-control",
    "torchpilco.experiments.biped_control:BipedControlConfig",
    "torchpilco.experiments.biped_control:run",
)


def _resolve(cfg: Any) -> type:
    if dataclasses.is_dataclass(cfg) and isinstance(cfg, type):
        return cfg
    resolved = cfg()
    if not (dataclasses.is_dataclass(resolved) and isinstance(resolved, type)):
        raise TypeError(f"experiment configuration {resolved!r} is not a dataclass")
    return resolved


def parse_value(text: str, annotation: Any) -> Any:
    """Parse ``text`` as a value of the type ``annotation`` (a dataclass field's type).

    Handles ``bool``, ``int``, ``float``, ``str``, optional types (``none``) and
    tuples/lists of those (comma separated).
    """
    origin = typing.get_origin(annotation)
    args = typing.get_args(annotation)
    if origin in (typing.Union, types.UnionType):
        if text.strip().lower() in ("none", "null") and type(None) in args:
            return None
        errors = []
        for a in args:
            if a is type(None):
                continue
            try:
                return parse_value(text, a)
            except (TypeError, ValueError) as err:
                errors.append(str(err))
        raise ValueError(f"cannot parse {text!r} as {annotation}: {'; '.join(errors)}")
    if origin in (list, tuple, Sequence):
        inner = args[0] if args else str
        items = [parse_value(t.strip(), inner) for t in text.split(",") if t.strip()]
        return tuple(items) if origin is tuple else items
    if annotation is bool:
        low = text.strip().lower()
        if low in ("1", "true", "yes", "on"):
            return True
        if low in ("0", "false", "no", "off"):
            return False
        raise ValueError(f"cannot parse {text!r} as a boolean (true/false)")
    if annotation is int:
        return int(text)
    if annotation is float:
        return float(text)
    if annotation is str or annotation is Any:
        return text
    raise TypeError(f"fields of type {annotation} cannot be set from the command line")


def build_config(config_cls: type, overrides: dict[str, str]) -> Any:
    """A configuration with fields overridden from strings.

    Args:
        config_cls: the dataclass.
        overrides: field name -> value text.

    Returns:
        The configuration instance.

    Raises:
        ValueError: an unknown field or a value that does not parse.
    """
    return config_cls(**parse_fields(config_cls, overrides))


def parse_fields(config_cls: type, overrides: dict[str, str], flag: str = "--set") -> dict:
    """Field values of the dataclass ``config_cls`` parsed from strings.

    Args:
        config_cls: the dataclass.
        overrides: field name -> value text.
        flag: how the values were given, for the error message (``"--set"``; ``""``
            for none).

    Returns:
        Field name -> parsed value.

    Raises:
        ValueError: an unknown field or a value that does not parse.
    """
    hints = typing.get_type_hints(config_cls)
    fields = {f.name for f in dataclasses.fields(config_cls)}
    values = {}
    for key, text in overrides.items():
        if key not in fields:
            raise ValueError(
                f"{config_cls.__name__} has no field {key!r}; fields: {', '.join(sorted(fields))}"
            )
        try:
            values[key] = parse_value(text, hints[key])
        except (TypeError, ValueError) as err:
            where = f"{flag} " if flag else ""
            raise ValueError(f"{where}{key}={text}: {err}") from err
    return values


def _key_value(text: str) -> tuple[str, str]:
    key, sep, value = text.partition("=")
    if not sep or not key.strip():
        raise argparse.ArgumentTypeError(f"expected key=value, got {text!r}")
    return key.strip(), value.strip()


def parse_sets(texts: Sequence[str], flag: str = "--set") -> dict[str, str]:
    """Field name -> value text of ``KEY=VALUE`` texts, as ``--set`` reads them.

    The texts are split at their first ``=``; a key given twice keeps its last value,
    as on the command line. Scripts that take ``--set`` use this, then
    :func:`build_config` (or :func:`parse_fields`) for the values.

    Args:
        texts: ``KEY=VALUE`` texts, e.g. ``["exploration=-0.75", "iterations=2"]``.
        flag: how the texts were given, for the error message.

    Returns:
        Key -> value text, both stripped of surrounding blanks.

    Raises:
        ValueError: a text without ``=`` or with an empty key.
    """
    pairs = {}
    for text in texts:
        try:
            key, value = _key_value(text)
        except argparse.ArgumentTypeError as err:
            raise ValueError(f"{flag}: {err}") from None
        pairs[key] = value
    return pairs


def _parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="torchpilco",
        description="Run PILCO learning experiments (data-efficient model-based policy search).",
    )
    parser.add_argument("-v", "--verbose", action="count", default=0, help="more log output")
    sub = parser.add_subparsers(dest="command", metavar="EXPERIMENT")
    sub.add_parser("list", help="list the experiments and their settings")
    for name in EXPERIMENTS:
        p = sub.add_parser(name, help=f"run the {name} experiment")
        p.add_argument("--seed", type=int, help="random seed of the run")
        p.add_argument("--iterations", type=int, help="learning iterations in total")
        p.add_argument(
            "--resume", action="store_true", help="continue from the checkpoint in --out"
        )
        p.add_argument(
            "--branch",
            metavar="CHECKPOINT",
            help="go on from another run's checkpoint under these settings (experiments "
            "with a 'branch' field)",
        )
        p.add_argument("--recording", metavar="PATH", help="Rerun .rrd file ('none': no recording)")
        p.add_argument("--out", metavar="DIR", help="output folder (checkpoints, learning curve)")
        p.add_argument(
            "--propagator",
            choices=("moment_matching", "particles", "linearization"),
            help="uncertainty propagation",
        )
        p.add_argument("--no-progress", action="store_true", help="hide the progress bars")
        p.add_argument(
            "--seeds",
            metavar="LIST",
            help="a study over seeds, e.g. 0-9 or 0,3,5 (experiments with a 'seeds' field)",
        )
        p.add_argument("--backend", choices=("local", "ray"), help="where a study runs its seeds")
        p.add_argument("--workers", type=int, metavar="N", help="seeds of a study run at once")
        p.add_argument(
            "--threads",
            type=int,
            metavar="N",
            help="torch CPU threads (1 is often fastest: PILCO runs many small operations)",
        )
        p.add_argument(
            "--set",
            dest="overrides",
            action="append",
            default=[],
            type=_key_value,
            metavar="KEY=VALUE",
            help="override a configuration field (repeatable)",
        )
        p.add_argument(
            "--preset",
            metavar="NAME",
            help="start from a named set of settings (the configuration's PRESETS, e.g. "
            "compass-gait's 'walk'); --set and the flags above override it",
        )
        p.add_argument(
            "--show-config", action="store_true", help="print the configuration and exit"
        )
    return parser


def _list_experiments() -> str:
    lines = []
    for name, (cfg, _) in EXPERIMENTS.items():
        cls = _resolve(cfg)
        lines.append(f"{name}: {cls.__name__}")
        for f in dataclasses.fields(cls):
            default = f.default if f.default is not dataclasses.MISSING else f.default_factory()  # type: ignore[misc,operator]
            lines.append(f"    {f.name} = {default!r}")
        for preset, settings in getattr(cls, "PRESETS", {}).items():
            text = " ".join(f"{k}={v}" for k, v in settings.items())
            lines.append(f"    --preset {preset}: {text}")
    return "\n".join(lines)


#: the summary keys printed after a run, and after a study over seeds
_RUN_KEYS = ("task", "solved", "solved_at_seconds", "iterations", "data_seconds",
             "stopped_by_wall_time")  # fmt: skip
_STUDY_KEYS = ("task", "success_rate", "median_solved_model_seconds", "median_seconds_at_success",
               "iterations", "data_seconds")  # fmt: skip


def _short(value: Any) -> str:
    """A summary value for the last line: floats to 6 significant digits (12.1, not
    12.100000000000001)."""
    return f"{value:.6g}" if isinstance(value, float) else str(value)


def main(argv: Sequence[str] | None = None) -> int:
    """Entry point of the ``torchpilco`` command. Returns the exit status."""
    parser = _parser()
    args = parser.parse_args(argv)
    if args.command is None:
        parser.print_help()
        return 2
    if args.command == "list":
        print(_list_experiments())
        return 0
    logging.basicConfig(
        level=logging.DEBUG if args.verbose > 1 else logging.INFO,
        format="%(asctime)s %(name)s: %(message)s",
        stream=sys.stderr,
    )
    cfg_spec, run = EXPERIMENTS[args.command]
    cfg_cls = _resolve(cfg_spec)
    overrides = {}
    if args.preset is not None:
        presets = getattr(cfg_cls, "PRESETS", {})
        if args.preset not in presets:
            parser.error(
                f"{args.command} has no preset {args.preset!r}; its presets are {sorted(presets)}"
            )
        overrides.update(presets[args.preset])
    overrides.update(args.overrides)
    named = {
        "seed": args.seed,
        "iterations": args.iterations,
        "recording": args.recording,
        "out": args.out,
        "propagator": args.propagator,
        "seeds": args.seeds,
        "backend": args.backend,
        "workers": args.workers,
        "branch": args.branch,
    }
    for key, value in named.items():
        if value is not None:
            overrides[key] = str(value)
    if args.resume:
        overrides["resume"] = "true"
    if args.no_progress:
        overrides["progress"] = "false"
    try:
        config = build_config(cfg_cls, overrides)
    except ValueError as err:
        parser.error(str(err))
    if args.show_config:
        print(config)
        return 0
    import torch

    torch.set_default_dtype(torch.float64)
    if args.threads is not None:
        if args.threads < 1:
            parser.error(f"--threads must be positive, got {args.threads}")
        torch.set_num_threads(args.threads)
    result = run(config)
    summary = getattr(result, "summary", None)
    if summary:
        keys = _STUDY_KEYS if "success_rate" in summary else _RUN_KEYS
        print(" ".join(f"{k}={_short(summary[k])}" for k in keys if k in summary))
    return 0


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
