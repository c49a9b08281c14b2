"""The shipped models and which one to use: one table, :data:`MODELS`.

Every file in the repository's ``pretrained/`` has one row: its network kind, the module
counts it was trained at (a curriculum for the factorised network), the distributions it was
trained on, the sizes each test protocol measured it at, and the (protocol, n) pairs for which
it is the model to use (``best``). The measurements and the commands that made them are in
``pretrained/README.md`` (the model card); the rule behind ``best`` is the highest success of
the policy alone, sampled (the paper's test metric), ties broken by loop-free greedy success,
among the models measured at that n under that protocol; above 13 modules, where
:func:`~msrs_torchrl.planning.plan` plans by policy search alone, the best search on the same
pairs (success, then moves over the lower bound) decides.

``protocol="paper"``: the paper's line start to random-growth goals; ``"general"``: random
starts to goals uniform over every shape (``evaluate.py protocol=...``).

    >>> from msrs_torchrl.pretrained import best_model
    >>> best_model(8, "paper").file
    'factorised8_paper.pt'

The files are found next to the package (the repository's ``pretrained/``, as in a checkout
or an editable install), or in ``$MSRS_PRETRAINED_DIR`` when that is set.
"""

from __future__ import annotations

import functools
import os
from dataclasses import dataclass
from pathlib import Path

__all__ = [
    "PROTOCOLS",
    "PretrainedModel",
    "MODELS",
    "PRETRAINED_DIR",
    "pretrained_dir",
    "pretrained_path",
    "best_model",
    "served_sizes",
    "protocol_for_start",
    "load_pretrained",
]

#: ``paper``: line start -> random-growth goals; ``general``: random start -> uniform goal.
PROTOCOLS = ("paper", "general")

#: The repository's ``pretrained/`` (next to the package in a checkout or an editable install).
PRETRAINED_DIR = Path(__file__).resolve().parents[1] / "pretrained"


@dataclass(frozen=True)
class PretrainedModel:
    """One shipped model.

    ``file``: its name in ``pretrained/``; ``kind``: ``mlp`` (sizes depend on n: runs at its
    own n only) or ``factorised`` (weights independent of n: runs at any n); ``trained_n``:
    the module count of its last training stage; ``stages``: every module count it was trained
    at, in order; ``training``: ``paper`` (line starts, growth goals), ``general`` (half of
    the starts and goals the paper's way, half random starts / uniform goals) or ``mixed``
    (growth goals from line and random starts, half each); ``seed``: its
    training seed; ``validated``: per protocol, the module counts it was measured at;
    ``best``: per protocol, the module counts for which it is the registry's choice. The name is
    ``<kind><trained_n>_<training>.pt``, with a variant before ``.pt`` where two files share
    those (``factorised50_mixed_walls.pt``).
    """

    file: str
    kind: str
    trained_n: int
    stages: tuple[int, ...]
    training: str
    seed: int
    validated: dict
    best: dict

    @property
    def path(self) -> Path:
        return pretrained_path(self.file)

    def serves(self, n: int, protocol: str) -> bool:
        return n in self.best.get(protocol, ())


def _model(file, kind, stages, training, seed, validated, best=None) -> PretrainedModel:
    return PretrainedModel(file, kind, stages[-1], tuple(stages), training, seed, validated, best or {})


#: Every shipped model (``pretrained/README.md`` has each one's numbers and commands).
MODELS: tuple[PretrainedModel, ...] = (
    _model("mlp4_paper.pt", "mlp", (4,), "paper", 0,
           {"paper": (4,), "general": (4,)}, {"paper": (4,)}),
    _model("mlp4_general.pt", "mlp", (4,), "general", 0,
           {"paper": (4,), "general": (4,)}, {"general": (4,)}),
    _model("mlp6_paper.pt", "mlp", (6,), "paper", 2,
           {"paper": (6,), "general": (6,)}),
    _model("mlp6_general.pt", "mlp", (6,), "general", 0,
           {"paper": (6,), "general": (6,)}),
    _model("mlp8_paper.pt", "mlp", (8,), "paper", 0,
           {"paper": (8,)}),
    _model("factorised4_paper.pt", "factorised", (4,), "paper", 0,
           {"paper": (4, 6, 8)}),
    _model("factorised6_paper.pt", "factorised", (4, 6), "paper", 0,
           {"paper": (4, 6, 8, 9, 10)}),
    _model("factorised6_general.pt", "factorised", (4, 6), "general", 0,
           {"paper": (6, 8), "general": (6, 8, 10)}, {"general": (6, 8, 10)}),
    _model("factorised8_paper.pt", "factorised", (4, 6, 8), "paper", 0,
           {"paper": (4, 6, 8, 9, 10), "general": (8,)}, {"paper": (6, 8, 9)}),
    _model("factorised10_paper.pt", "factorised", (4, 6, 8, 10), "paper", 0,
           {"paper": (10,), "general": (10,)}, {"paper": (10,)}),
    _model("factorised14_paper.pt", "factorised", (4, 6, 8, 10, 14), "paper", 0,
           {"paper": (14,)}, {"paper": (14,)}),
    _model("factorised20_paper.pt", "factorised", (4, 6, 8, 10, 14, 20), "paper", 0,
           {"paper": (4, 6, 8, 10, 14, 20, 30, 50)}),
    # factorised20_paper.pt's actor distilled from its own policy search (experiments/distill_search.py),
    # then from its failures, at 20 modules and at 4, 6, 8 and 10 in the same network
    _model("factorised20_mixed.pt", "factorised", (4, 6, 8, 10, 14, 20), "mixed", 5,
           {"paper": (4, 6, 8, 10, 20, 50)}),
    # Served at 20 by its search (500 of 500, 1.0511 x the bound against 1.0518) until the file below.
    _model("factorised50_mixed.pt", "factorised", (4, 6, 8, 10, 14, 20, 30, 50), "mixed", 15,
           {"paper": (4, 6, 8, 10, 20, 50)}),
    # factorised50_mixed.pt distilled three more rounds on displaced-module endgames, anchored to
    # it, with goal tokens that see their 26 neighbouring cells (network.goal_neighbourhood):
    # the "walls" variant. At 20 by its search (500 of 500, 1.0503 x the bound against 1.0511);
    # at 50 no model is served (plan() searches there, and 100 plans take hours).
    _model("factorised50_mixed_walls.pt", "factorised", (4, 6, 8, 10, 14, 20, 30, 50), "mixed", 30,
           {"paper": (4, 6, 8, 10, 20, 50)}, {"paper": (20,)}),
)


def pretrained_dir() -> Path:
    """Where the shipped files are: ``$MSRS_PRETRAINED_DIR`` if set, else :data:`PRETRAINED_DIR`."""
    override = os.environ.get("MSRS_PRETRAINED_DIR")
    return Path(override).expanduser() if override else PRETRAINED_DIR


def pretrained_path(file: str) -> Path:
    """The path of a shipped file by its name (``"factorised8_paper.pt"``); ``FileNotFoundError``
    naming the directory when it is not there."""
    names = {m.file for m in MODELS}
    if file not in names:
        raise ValueError(f"no shipped model is called {file!r}; the shipped models are {sorted(names)}")
    path = pretrained_dir() / file
    if not path.is_file():
        raise FileNotFoundError(
            f"shipped model {file} not found in {path.parent} (the repository's pretrained/; "
            "install the package editable from a checkout, or set MSRS_PRETRAINED_DIR)"
        )
    return path


def _check_protocol(protocol: str) -> str:
    if protocol not in PROTOCOLS:
        raise ValueError(f"protocol must be one of {PROTOCOLS}, got {protocol!r}")
    return protocol


def served_sizes(protocol: str) -> tuple[int, ...]:
    """The module counts the registry has a model for under ``protocol``, ascending."""
    _check_protocol(protocol)
    return tuple(sorted({n for m in MODELS for n in m.best.get(protocol, ())}))


def best_model(n: int, protocol: str = "paper") -> PretrainedModel:
    """The shipped model to use at ``n`` modules under ``protocol``; ``ValueError`` naming the
    sizes served when there is none."""
    _check_protocol(protocol)
    if isinstance(n, bool) or not isinstance(n, int):
        raise ValueError(f"the module count must be an int, got {n!r}")
    for model in MODELS:
        if model.serves(n, protocol):
            return model
    other = next(p for p in PROTOCOLS if p != protocol)
    raise ValueError(
        f"no shipped model for {n} modules under the {protocol} protocol: it serves "
        f"{', '.join(map(str, served_sizes(protocol)))} modules ({other} protocol: "
        f"{', '.join(map(str, served_sizes(other)))}); use method=exact, or a policy of your own"
    )


def protocol_for_start(start) -> str:
    """``"paper"`` when ``start`` is the paper's line (module by module), else ``"general"``."""
    import torch

    from msrs_torchrl.lattice import line_configuration

    start = torch.as_tensor(start)
    return "paper" if torch.equal(start.long(), line_configuration(start.shape[0])) else "general"


def load_pretrained(n: int, protocol: str = "paper", device: str = "cpu", file: str | None = None):
    """The registry's policy for ``n`` modules under ``protocol`` (:func:`best_model`), loaded
    for ``n`` modules (:func:`msrs_torchrl.load_policy`); ``file`` picks a shipped model by name
    instead. The policy's ``pretrained`` attribute is its :class:`PretrainedModel` row."""
    from msrs_torchrl.checkpoint import load_policy

    model = best_model(n, protocol) if file is None else _by_file(file)
    policy = load_policy(pretrained_path(model.file), device=device, num_modules=n)
    policy.pretrained = model
    return policy


def _by_file(file: str) -> PretrainedModel:
    for model in MODELS:
        if model.file == file:
            return model
    raise ValueError(f"no shipped model is called {file!r}; the shipped models are {sorted(m.file for m in MODELS)}")


@functools.lru_cache(maxsize=8)
def _cached_policy(n: int, protocol: str, device: str):
    """:func:`load_pretrained` once per process (for :func:`msrs_torchrl.planning.plan`)."""
    return load_pretrained(n, protocol, device)
