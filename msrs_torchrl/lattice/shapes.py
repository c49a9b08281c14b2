"""Starts and goals: the paper's line, random growth, random labelled configurations, and the
samplers by name (uniform goals over every shape come from :mod:`~msrs_torchrl.lattice.uniform`)."""

from __future__ import annotations

import functools

import torch

from msrs_torchrl.lattice.geometry import FACES, cell_keys, cells_of_keys
from msrs_torchrl.lattice.uniform import uniform_shape_goals

#: Goal distributions, name -> ``draw(num_modules, count, generator=, avoid=)``: the paper's
#: random growth, uniform over every shape, or a mixture of the two (each goal from either with
#: probability 1/2). A new distribution is one entry here (``env.goal_sampler=<name>``).
GOAL_SAMPLER_REGISTRY: dict = {}
#: Start distributions, name -> ``draw(num_modules, count, generator=)``: the paper's line,
#: random labelled configurations, or a mixture of the two (``env.start=<name>``).
START_SAMPLER_REGISTRY: dict = {}


def sample_goals(
    sampler: str, num_modules: int, count: int, generator: torch.Generator | None = None, avoid=None
) -> torch.Tensor:
    """``count`` goals from ``sampler`` (a name of :data:`GOAL_SAMPLER_REGISTRY`), none matching ``avoid``."""
    if sampler not in GOAL_SAMPLER_REGISTRY:
        raise ValueError(f"goal sampler must be one of {GOAL_SAMPLERS}, got {sampler!r}")
    return GOAL_SAMPLER_REGISTRY[sampler](num_modules, count, generator=generator, avoid=avoid)


def mixed_goals(num_modules: int, count: int, generator: torch.Generator | None = None, avoid=None) -> torch.Tensor:
    """Growth or uniform goals, 1/2 each: both drawn for every row and one kept (batched, the
    same draws every time)."""
    growth = random_growth_goals(num_modules, count, generator=generator, avoid=avoid)
    uniform = uniform_shape_goals(num_modules, count, generator=generator, avoid=avoid)
    return torch.where(_coin(count, generator)[:, None, None], growth, uniform)


def _coin(count: int, generator: torch.Generator | None) -> torch.Tensor:
    device = generator.device if generator is not None else torch.device("cpu")
    return (torch.rand(count, generator=generator, device=device) < 0.5).cpu()


def sample_starts(
    sampler: str, num_modules: int, count: int, generator: torch.Generator | None = None
) -> torch.Tensor:
    """``count`` start configurations from ``sampler`` (a name of :data:`START_SAMPLER_REGISTRY`)."""
    if sampler not in START_SAMPLER_REGISTRY:
        raise ValueError(f"start sampler must be one of {START_SAMPLERS}, got {sampler!r}")
    return START_SAMPLER_REGISTRY[sampler](num_modules, count, generator=generator)


def line_starts(num_modules: int, count: int, generator: torch.Generator | None = None) -> torch.Tensor:
    """``count`` copies of the paper's line (``generator`` unused: the same draws interface)."""
    return line_configuration(num_modules).expand(count, -1, -1).clone()


def mixed_starts(num_modules: int, count: int, generator: torch.Generator | None = None) -> torch.Tensor:
    """Random configurations, each replaced by the line with probability 1/2."""
    starts = random_configurations(num_modules, count, generator=generator)
    starts[_coin(count, generator)] = line_configuration(num_modules)
    return starts


def line_configuration(num_modules: int) -> torch.Tensor:
    """The paper's start: a straight line along y, ``0, 1, ..., k, -1, ..., -(n - 1 - k)``, k = n // 2."""
    k = num_modules // 2
    ys = [0] + list(range(1, k + 1)) + [-i for i in range(1, num_modules - k)]
    cells = torch.zeros(num_modules, 3, dtype=torch.int64)
    cells[:, 1] = torch.tensor(ys)
    return cells


def random_growth_goals(
    num_modules: int,
    batch: int,
    generator: torch.Generator | None = None,
    avoid: torch.Tensor | None = None,
    device: torch.device | str = "cpu",
) -> torch.Tensor:
    """The paper's goal generator, batched: grow from the origin by picking an existing cell
    uniformly and a face uniformly, adding the neighbour if it is new, until n cells.

    Goals that match ``avoid`` (``(n, 3)`` or ``(batch, n, 3)``, e.g. the start) are redrawn.
    Returns ``(batch, n, 3)`` with the origin first. Cells are handled as keys (one int64
    each, empty slots -1), so a growth round is a few ``(batch, n)`` operations; the draws
    are those of :func:`~msrs_torchrl.lattice.reference.reference_random_growth_goals`.
    """
    gen_device = generator.device if generator is not None else torch.device("cpu")
    origin, face_steps = _growth_constants(gen_device)
    # Batch last, (n, batch): every operation runs along contiguous rows of the batch. Row n
    # takes the writes of the environments that add nothing this round.
    empty = torch.full((num_modules + 1, 1), -1, dtype=torch.int64, device=gen_device)
    empty[0] = origin
    keys = empty.expand(-1, batch).clone()
    cells = keys[:num_modules]
    count = torch.ones(batch, dtype=torch.int64, device=gen_device)
    todo = torch.ones(batch, dtype=torch.bool, device=gen_device)
    avoid_keys = None if avoid is None else cell_keys(avoid.to(gen_device)).reshape(-1, num_modules).T[None]
    while True:
        growing = todo & (count < num_modules)
        if not growing.any():
            if avoid_keys is None:
                break
            # n distinct keys each among the n avoided ones: the same set
            again = (cells[:, None, :] == avoid_keys).any(1).all(0) & todo
            todo = again
            if not again.any():
                break
            keys[:, again] = empty
            count[again] = 1
            continue
        pick = (torch.rand(batch, generator=generator, device=gen_device) * count).long()
        face = torch.randint(6, (batch,), generator=generator, device=gen_device)
        candidate = cells.gather(0, pick[None]) + face_steps.index_select(0, face)  # (1, batch)
        add = growing > (cells == candidate).any(0)  # growing and not present
        keys.scatter_(0, torch.where(add, count, num_modules)[None], candidate)
        count += add
    return cells_of_keys(cells.T.contiguous()).to(device)


@functools.lru_cache(maxsize=8)
def _growth_constants(device: torch.device) -> tuple[int, torch.Tensor]:
    """The origin's cell key and the key steps of the six faces."""
    origin = int(cell_keys(torch.zeros(3, dtype=torch.int64)))
    return origin, (cell_keys(FACES) - origin).to(device)


def random_configurations(
    num_modules: int,
    batch: int,
    generator: torch.Generator | None = None,
    device: torch.device | str = "cpu",
) -> torch.Tensor:
    """Random labelled configurations: a random-growth shape with modules labelled in a random
    order, re-centred on module 0."""
    shapes = random_growth_goals(num_modules, batch, generator=generator)
    order = torch.rand(batch, num_modules, generator=generator, device=shapes.device).argsort(-1)
    labelled = shapes.gather(1, order[..., None].expand(-1, -1, 3))
    return (labelled - labelled[:, :1]).to(device)


# --------------------------------------------------------------------------- validation


GOAL_SAMPLER_REGISTRY.update(growth=random_growth_goals, uniform=uniform_shape_goals, mixed=mixed_goals)
START_SAMPLER_REGISTRY.update(line=line_starts, random=random_configurations, mixed=mixed_starts)
#: The names of the registered distributions (config choices).
GOAL_SAMPLERS = tuple(GOAL_SAMPLER_REGISTRY)
START_SAMPLERS = tuple(START_SAMPLER_REGISTRY)
