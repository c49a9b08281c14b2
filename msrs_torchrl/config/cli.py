"""What ``train.py`` and ``evaluate.py`` share on the command line: the ``modules=N``
spelling, composing configs without a script, the runtime settings, and one-line errors."""

from __future__ import annotations

import difflib
import itertools
import math
import re
import shutil
import sys
from collections.abc import Callable, Sequence
from pathlib import Path

import torch
from omegaconf import DictConfig, OmegaConf

from msrs_torchrl.allocator import keep_freed_memory
from msrs_torchrl.config.schema import register_configs
from msrs_torchrl.config.validation import ConfigError

__all__ = [
    "CONF_DIR",
    "module_overrides",
    "compose_config",
    "check_overrides",
    "module_presets",
    "module_preset",
    "existing_file",
    "apply_runtime",
    "exit_on_error",
    "remove_if_only_hydra",
]

#: The repository's ``conf/`` (next to the package in a checkout or an editable install).
CONF_DIR = Path(__file__).resolve().parents[2] / "conf"

_MODULES = re.compile(r"^(?P<prefix>\+{0,2}|~)(?P<key>modules|env\.num_modules)=(?P<values>\d+(?:,\d+)*)$")


def module_overrides(overrides: Sequence[str], key: str | None = None) -> list[str]:
    """Let users write ``modules=6`` (and ``-m modules=4,6``) in every script.

    ``key=None`` (``train.py``): ``modules`` is the preset group ``conf/modules``, but Hydra
    reads ``6`` as an int and refuses ints as group choices ("Config group override must be
    a string or a list"), so the choices are quoted: ``modules=6`` -> ``modules='6'``.
    ``key="num_modules"`` (``evaluate.py``, which has no presets): ``modules=N`` and
    ``env.num_modules=N`` set that key. Other overrides pass unchanged.
    """
    out = []
    for arg in overrides:
        match = _MODULES.match(arg)
        if match and key is not None:
            arg = f"{key}={match['values']}"
        elif match and match["key"] == "modules":
            arg = f"{match['prefix']}modules=" + ",".join(f"'{v}'" for v in match["values"].split(","))
        out.append(arg)
    return out


def compose_config(config_name: str = "config", overrides: Sequence[str] = (), conf_dir: Path | str | None = None) -> DictConfig:
    """The config a script would run with, from Python (tests, notebooks, benchmarks):
    ``compose_config("config", ["modules=6", "epochs=10"])``. ``modules=N`` is spelled as
    on the command line; the result has no ``hydra`` node."""
    from hydra import compose, initialize_config_dir

    register_configs()
    register_resolvers()
    key = "num_modules" if config_name == "evaluate" else None
    with initialize_config_dir(config_dir=str(Path(conf_dir or CONF_DIR).resolve()), version_base="1.3"):
        return compose(config_name=config_name, overrides=module_overrides(list(overrides), key))


def apply_runtime(device: str, threads: int) -> None:
    """Set torch's threads (0 keeps torch's default), keep freed memory in the process
    (:func:`msrs_torchrl.allocator.keep_freed_memory`) and check the device exists."""
    keep_freed_memory()
    if threads:
        torch.set_num_threads(threads)
    if str(device).startswith("cuda") and not torch.cuda.is_available():
        raise ValueError(f"device={device} was asked for but CUDA is not available")
    if str(device).startswith("mps") and not torch.backends.mps.is_available():
        raise ValueError(f"device={device} was asked for but MPS is not available")


def exit_on_error(task: Callable[[], object], run_dir: Path | None = None, output_subdir: str | None = None):
    """Run ``task``; bad input (``ValueError``, ``OSError``: our config, checkpoint and file
    errors) prints one ``error: ...`` line and exits with status 2. A Hydra run directory that
    then holds nothing but Hydra's own files is removed, so failed runs leave no empty runs;
    so is the record a failed resume added to a run's ``.hydra`` (``output_subdir``)."""
    try:
        return task()
    except (ValueError, OSError) as err:
        if run_dir is not None:
            _clean_failed_run(Path(run_dir), output_subdir)
        print(f"error: {err}", file=sys.stderr)
        sys.exit(2)


def _clean_failed_run(run_dir: Path, output_subdir: str | None) -> None:
    if output_subdir and Path(output_subdir).name.startswith("resumed-"):
        shutil.rmtree(run_dir / output_subdir, ignore_errors=True)
        if (run_dir / ".hydra").is_dir() and not any((run_dir / ".hydra").iterdir()):
            (run_dir / ".hydra").rmdir()
        for log in run_dir.glob("*.log"):  # Hydra's job log, opened for this attempt only
            if log.stat().st_size == 0:
                log.unlink()
    remove_if_only_hydra(run_dir)


def remove_if_only_hydra(run_dir: Path) -> bool:
    """Delete ``run_dir`` if all it holds is Hydra's ``.hydra/`` folder and its job log."""
    run_dir = Path(run_dir)
    if not run_dir.is_dir():
        return False
    for item in run_dir.iterdir():
        if item.name == ".hydra" and item.is_dir():
            continue
        if item.suffix == ".log" and item.is_file():
            continue
        return False
    shutil.rmtree(run_dir, ignore_errors=True)
    return True


def _run_dir(resume, fresh: str) -> str:
    """``hydra.run.dir``: a resumed run writes into its own directory, a new one into ``fresh``."""
    return str(resume) if resume not in (None, "", "None", "null") else fresh


def _output_subdir(resume, stamp: str) -> str:
    """``hydra.output_subdir``: a resume keeps the run's original ``.hydra`` record."""
    return ".hydra" if resume in (None, "", "None", "null") else f".hydra/resumed-{stamp}"


def register_resolvers() -> None:
    """The resolvers ``conf/config.yaml``'s ``hydra:`` node uses."""
    if not OmegaConf.has_resolver("msrs_run_dir"):
        OmegaConf.register_new_resolver("msrs_run_dir", _run_dir)
        OmegaConf.register_new_resolver("msrs_output_subdir", _output_subdir)


# --------------------------------------------------------------------------- pre-flight

_NO_RESUME = (None, "", "None", "null")


def check_overrides(config_name: str, argv: Sequence[str], conf_dir: Path | str | None = None,
                    max_combinations: int = 32) -> None:
    """Compose ``config_name`` (``"config"``: train.py, ``"evaluate"``, ``"plan"``) with a script's command
    line ``argv`` (as typed: ``modules=N`` is spelled here), validate it and check the paths
    it names, before Hydra starts (and creates a run directory). Raises
    :class:`~msrs_torchrl.config.validation.ConfigError`, one line ``<key>: <reason>``, in place
    of Hydra's and OmegaConf's multi-line composition errors: ``epochs=many`` ->
    ``epochs: 'many' is not an int``; an unknown ``modules=N`` names the presets and
    ``env.num_modules``.

    Left to Hydra: ``--help`` and the other flags that do not run the config
    (``--hydra-help``, ``--info``, ``--shell-completion``, ``--version``, other config paths
    or names), ``hydra.*`` / ``hydra/...`` overrides and sweeps that only Hydra can expand
    (``glob(...)``, intervals). With ``-m``, each choice of a swept config group
    (``modules=4,6``) is composed, and the swept values of other keys (``seed=0,1``) are set on
    each composed config and checked: every combination up to ``max_combinations`` (values:
    8 times as many), beyond that every choice once, the other sweeps at their first. Configs
    other than ``config`` and ``evaluate``, and any under ``--cfg``, are only composed.
    """
    from hydra import compose, initialize_config_dir
    from hydra.core.override_parser.overrides_parser import OverridesParser
    from hydra.errors import HydraException

    args = _hydra_args(argv, config_name)
    if args is None:
        return
    key = "num_modules" if config_name in ("evaluate", "plan") else None
    raw = list(args.overrides)
    spelled = module_overrides(raw, key)
    parser = OverridesParser.create()
    conf = Path(conf_dir or CONF_DIR).resolve()
    fixed: list[str] = []
    group_sweeps: list[list[str]] = []  # config groups (modules=4,6): each choice composed
    value_sweeps: list[list] = []  # plain values (seed=0,1): each set on a composed config
    values: dict[str, str] = {}  # key -> the value as typed, for the messages
    for typed, arg in zip(raw, spelled):
        name, _, value = typed.partition("=")
        name = name.lstrip("+~")
        try:
            override = parser.parse_override(arg)
        except HydraException as err:
            raise ConfigError(f"{name}: cannot read {typed!r} as key=value ({_first_line(err)})") from None
        if override.is_hydra_override() or override.key_or_group == "hydra":
            continue
        values[override.key_or_group] = value
        if config_name == "evaluate" and override.key_or_group == "modules":
            raise ConfigError(f"modules: {value!r} is not a module count (evaluate.py takes modules=N, "
                              "N the module count the checkpoint was trained for)")
        if not override.is_sweep_override():
            fixed.append(arg)
        elif not args.multirun:
            as_list = "" if (conf / name).is_dir() else f", or write {name}=[{value}] for a list"
            raise ConfigError(f"{name}: {value!r} is several values: add -m to sweep them{as_list}")
        elif override.is_discrete_sweep() and override.value_type.name != "GLOB_CHOICE_SWEEP":
            element = override.get_key_element()
            choices = [f"{element}={v}" for v in override.sweep_string_iterator()]
            if (conf / override.key_or_group).is_dir() or override.get_key_element() != override.key_or_group:
                group_sweeps.append(choices)
            else:
                value_sweeps.append([parser.parse_override(choice) for choice in choices])
        # other sweeps (glob, interval) are expanded by Hydra's sweeper alone

    register_configs()
    register_resolvers()
    with initialize_config_dir(config_dir=str(conf), version_base="1.3"):
        for groups in _combinations(group_sweeps, max_combinations):
            first = [sweep[0].input_line for sweep in value_sweeps]
            try:
                cfg = compose(config_name=config_name, overrides=fixed + groups + first)
            except Exception as err:  # Hydra's and OmegaConf's composition errors
                raise ConfigError(_explain(err, config_name, values)) from None
            if args.cfg:  # --cfg prints the config and runs nothing: composing it was the check
                continue
            _check_composed(cfg, config_name)
            for combination in _combinations(value_sweeps, 8 * max_combinations)[1:]:
                try:  # every swept key is set again: no copy of the config needed
                    for override in combination:
                        OmegaConf.update(cfg, override.key_or_group, override.value(), merge=True)
                except Exception as err:
                    raise ConfigError(_explain(err, config_name, values)) from None
                _check_composed(cfg, config_name)


def _combinations(sweeps: list[list], most: int) -> list[list]:
    """Every combination of one choice per sweep, the first choices first; beyond ``most``,
    each choice once, the other sweeps at their first choice."""
    if math.prod(len(sweep) for sweep in sweeps) <= most:
        return [list(c) for c in itertools.product(*sweeps)]
    first = [sweep[0] for sweep in sweeps]
    return [first] + [first[:i] + [choice] + first[i + 1:] for i, sweep in enumerate(sweeps) for choice in sweep[1:]]


def _hydra_args(argv: Sequence[str], config_name: str):
    """Hydra's own reading of ``argv``; None where the pre-flight is left to Hydra."""
    import argparse

    from hydra._internal.utils import get_args_parser

    if "--version" in argv:
        return None
    parser = get_args_parser()

    def refuse(message):  # Hydra's parser reports its own usage errors
        raise argparse.ArgumentError(None, message)

    parser.error = refuse
    try:
        args, unknown = parser.parse_known_args(list(argv))
    except argparse.ArgumentError:
        return None
    elsewhere = (args.help, args.hydra_help, args.shell_completion, args.info, args.config_path,
                 args.config_dir, args.experimental_rerun, args.config_name not in (None, config_name))
    return None if unknown or any(elsewhere) else args


def _check_composed(cfg: DictConfig, config_name: str) -> None:
    """The script's own checks of a composed config, and the files it names."""
    from omegaconf.errors import OmegaConfBaseException

    from msrs_torchrl.config.validation import validate_config, validate_evaluate_config

    try:
        if config_name == "evaluate":
            plain = validate_evaluate_config(cfg)
            _require_file("checkpoint", plain["checkpoint"], "a policy.pt or checkpoints/last.pt")
            if plain["pairs_file"]:
                _require_file("pairs_file", plain["pairs_file"], "a JSON pairs file")
            return
        if config_name != "config":  # another script's config: composing it was the check
            return
        validate_config(cfg)
        if cfg.resume not in _NO_RESUME:  # what the directory holds is train.py's to judge
            run_dir = Path(str(cfg.resume)).expanduser()
            if run_dir.exists() and not run_dir.is_dir():
                raise ConfigError(f"resume: {run_dir} is a file, not a train.py run directory")
            if not run_dir.exists():
                raise ConfigError(f"checkpoint not found: resume={run_dir} does not exist (resume takes a train.py run directory)")
        elif cfg.network.init_from:
            _require_file("network.init_from", cfg.network.init_from, "a policy.pt or checkpoints/last.pt")
    except OmegaConfBaseException as err:  # e.g. an interpolation that does not resolve
        key = getattr(err, "full_key", None) or "config"
        raise ConfigError(f"{key}: {_first_line(err)}") from None


def _require_file(key: str, value, what: str) -> None:
    path = Path(str(value)).expanduser()
    if path.is_file():
        return
    if path.is_dir():
        inside = [str(p) for p in (path / "policy.pt", path / "checkpoints" / "last.pt") if p.is_file()]
        hint = f": {' or '.join(inside)}?" if inside and key != "pairs_file" else ""
        raise ConfigError(f"{key}: {path} is a directory, not {what}{hint}")
    raise ConfigError(f"{key}: no such file {path} ({what})")


def _first_line(err: BaseException) -> str:
    lines = [line.strip() for line in str(err).splitlines() if line.strip()]
    return lines[0] if lines else type(err).__name__


def _natural(name: str):
    return (0, int(name), "") if name.isdigit() else (1, 0, name)


_TYPE_NAMES = {"Integer": "an int", "Float": "a number", "Boolean": "a bool"}


def _explain(err: BaseException, config_name: str, values: dict[str, str]) -> str:
    """One line ``<key>: <reason>`` for a failed composition."""
    from hydra.errors import MissingConfigException

    if isinstance(err, MissingConfigException) and err.missing_cfg_file and "/" in err.missing_cfg_file:
        group, _, name = err.missing_cfg_file.rpartition("/")
        options = ", ".join(sorted(err.options or [], key=_natural))
        if group == "modules":
            other = f"env.num_modules={name}" if name.isdigit() else "env.num_modules=N"
            return (f"modules: no preset {name!r} in conf/modules/ (presets: {options}); "
                    f"for another module count set {other} and the settings it needs")
        return f"{group}: no option {name!r} (conf/{group}/ has: {options})"
    cause: BaseException | None = err
    while cause is not None and not getattr(cause, "full_key", None):
        cause = cause.__cause__ or cause.__context__
    message = _first_line(err)
    if cause is None:
        if match := re.search(r"An item is already at '([^']+)'", str(err)):
            return f"{match[1]}: already in the config: write {match[1]}=VALUE, without +"
        return message
    key = str(cause.full_key)
    reason = _first_line(cause)
    typed = values.get(key)
    if match := re.match(r"Value '(.*)' of type '\w+' could not be converted to (\w+)", reason):
        return f"{key}: {match[1]!r} is not {_TYPE_NAMES.get(match[2], match[2].lower())}"
    if match := re.match(r"Value '(.*)' is not a valid bool", reason):
        return f"{key}: {match[1]!r} is not a bool (true or false)"
    if match := re.match(r"Key '([^']+)' not in '(\w+)'", reason):
        known = _known_keys(config_name, key.rpartition(".")[0])
        close = difflib.get_close_matches(match[1], known, n=1)
        parent = key.rpartition(".")[0]
        hint = f" (did you mean {parent + '.' if parent else ''}{close[0]}?)" if close else ""
        return f"{key}: unknown config key{hint}"
    if reason.startswith("Invalid value assigned") and "ListConfig" in reason:
        return f"{key}: {typed!r} is not a list (write {key}=[a,b])"
    if re.match(r"field '[^']+' is not Optional", reason):
        return f"{key}: needs a value (null is not allowed here)"
    if match := re.match(r"Invalid type assigned: \w+ is not a subclass of (\w+)", reason):
        return f"{key}: is a group of settings, not a value (set {key}.KEY=VALUE)"
    return f"{key}: {reason}"


def _known_keys(config_name: str, parent: str) -> list[str]:
    """The schema's keys under ``parent`` (``""``: the top level)."""
    import dataclasses

    from msrs_torchrl.config.schema import EvaluateConfig, TrainConfig

    schema = {"config": TrainConfig, "evaluate": EvaluateConfig}.get(config_name)
    if schema is None:
        return []
    for part in filter(None, parent.split(".")):
        fields = {f.name: f for f in dataclasses.fields(schema)}
        factory = fields[part].default_factory if part in fields else None
        if not (isinstance(factory, type) and dataclasses.is_dataclass(factory)):
            return []
        schema = factory
    return [f.name for f in dataclasses.fields(schema)]


# --------------------------------------------------------------------------- argparse types

def module_presets(conf_dir: Path | str | None = None) -> list[str]:
    """The presets of ``conf/modules/`` (``modules=N`` of ``train.py``), in numeric order."""
    return sorted((p.stem for p in (Path(conf_dir or CONF_DIR) / "modules").glob("*.yaml")), key=_natural)


def module_preset(value: str) -> int:
    """``argparse`` type of a benchmark's ``--modules``: a preset of ``conf/modules/``."""
    import argparse

    if value not in module_presets():
        raise argparse.ArgumentTypeError(f"no preset {value!r} (conf/modules/ has: {', '.join(module_presets())})")
    return int(value)


def existing_file(value: str) -> Path:
    """``argparse`` type of a file that must exist (a checkpoint, a JSON to redraw)."""
    import argparse

    path = Path(value).expanduser()
    if not path.is_file():
        raise argparse.ArgumentTypeError(f"{'a directory, not a file' if path.is_dir() else 'no such file'}: {path}")
    return path
