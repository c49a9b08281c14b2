"""One entry point for every planning method: exact search (A*), certified bounded-suboptimal
search, policy-guided search, policy rollout, and ``auto``, which chains them; every plan
comes with a :class:`~msrs_torchrl.planning.astar.Certificate` (its length against a proven
lower bound on the optimum)."""

from __future__ import annotations

import time
from dataclasses import dataclass

from msrs_torchrl.envs import default_max_steps
from msrs_torchrl.planning.astar import ASTAR_MAX_MODULES, Certificate, astar_search
from msrs_torchrl.planning.bounds import moves_lower_bound
from msrs_torchrl.planning.exact import PathNotFoundError
from msrs_torchrl.planning.rollout import policy_rollout
from msrs_torchrl.planning.search import _check_single, policy_search
from msrs_torchrl.planning.shortcut import shortcut_plan

__all__ = ["plan", "plan_with_details", "PlanResult", "METHODS", "default_beam_widths", "default_max_moves"]

#: ``exact``: the optimal plan (A*); ``bounded``: a plan within ``weight`` (1.1) times the
#: optimum, certified (focal search); ``search``: policy-guided beam search; ``rollout``: one
#: loop-free greedy episode of the policy; ``auto``: policy search with widening beams, then
#: bounded search, then A*, each within ``time_limit`` seconds.
METHODS = ("exact", "bounded", "search", "rollout", "auto")

#: ``auto`` (and ``plan.py``'s ``max_moves: null``) searches this deep at least; more where
#: plans are longer (``default_max_steps``).
MIN_DEFAULT_MOVES = 64


def default_max_moves(n: int) -> int:
    """``auto``'s depth (and ``plan.py``'s when ``max_moves`` is null): 64 moves, or the
    training horizon at ``n`` modules where that is longer (80 at 14 modules, 160 at 20, 360 at 30)."""
    return max(MIN_DEFAULT_MOVES, default_max_steps(n))


def default_beam_widths(n: int) -> tuple[int, ...]:
    """``auto``'s beams (and ``plan.py``'s when ``beam_widths`` is null): 512 then 4,096 to 13
    modules; above, where a plan is tens of moves and each level costs more, 64 then 256 (the
    beam that planned every pair measured at 14 to 50 modules, docs/large-n.md)."""
    return (512, 4096) if n <= ASTAR_MAX_MODULES else (64, 256)


@dataclass
class PlanResult:
    """What :func:`plan_with_details` found: ``actions`` (global action indices), ``method``
    (the one asked for), ``used`` (what produced the plan: ``"exact"``, ``"search (beam 512)"``,
    ``"rollout"``), ``optimal`` (True when the exact planner made it), ``model`` (the shipped
    model's file when the registry chose the policy, else None) and ``seconds`` (planning time,
    loading the policy not included)."""

    actions: list[int]
    method: str
    used: str
    optimal: bool
    model: str | None = None
    seconds: float = 0.0
    certificate: Certificate | None = None
    shortcut_cut: int | None = None  # moves shortcut=True cut out (None: not asked, or an exact plan)


def _heuristic_search(start, goal, weight: float, time_limit: float | None, max_nodes: int | None = None):
    """A* (``weight=1``) or focal search: ``(actions, certificate)``."""
    n = _check_single(start, None, "start", origin=True).shape[0]
    if n > ASTAR_MAX_MODULES:
        kind = "exact" if weight == 1 else "bounded"
        raise ValueError(f"method={kind!r} plans up to {ASTAR_MAX_MODULES} modules (its heuristic's limit), got {n}; "
                         "use method='search' or 'auto' with a policy")
    budgets = {"time_limit": time_limit} if max_nodes is None else {"time_limit": time_limit, "max_nodes": max_nodes}
    result = astar_search(start, goal, weight, **budgets)
    return result.actions, result.certificate


def _auto(start, goal, policy, beam_widths=None, max_depth: int | None = None, exact: bool = True,
          weight: float = 1.1, time_limit: float | None = 120.0) -> tuple[list[int], str, Certificate | None]:
    """Policy search at each of ``beam_widths`` in turn (None: :func:`default_beam_widths`),
    up to ``max_depth`` moves (None: :func:`default_max_moves`), then (``exact=True``) focal
    search within ``weight`` x the optimum, then A*, each of the last two within ``time_limit``
    seconds: the learned planner's speed where it succeeds, a certified plan where it does
    not, and a clear error past the last."""
    n = _check_single(start, None, "start", origin=True).shape[0]
    beam_widths = default_beam_widths(n) if beam_widths is None else beam_widths
    max_depth = default_max_moves(n) if max_depth is None else max_depth
    if isinstance(beam_widths, int) or not beam_widths:
        raise ValueError(f"beam_widths must be a non-empty sequence of ints, got {beam_widths!r}")
    for width in beam_widths:
        try:
            return policy_search(policy, start, goal, beam_width=width, max_depth=max_depth), f"search (beam {width})", None
        except PathNotFoundError:
            continue
    if n > ASTAR_MAX_MODULES:
        raise PathNotFoundError(
            f"policy search found no plan within {max_depth} moves at beam widths {list(beam_widths)}, and "
            f"certified search plans up to {ASTAR_MAX_MODULES} modules ({n} here): try a wider beam or a larger max_depth"
        )
    if not exact:
        raise PathNotFoundError(
            f"policy search found no plan within {max_depth} moves at beam widths {list(beam_widths)}; "
            "allow exact=True (certified search as the last resort) or a wider beam"
        )
    reached = []
    for w, used in ((weight, f"bounded (w = {weight:g})"), (1.0, "exact")):
        try:
            actions, certificate = _heuristic_search(start, goal, w, time_limit)
            return actions, used, certificate
        except PathNotFoundError as err:
            reached.append(f"{used}: {err}")
    raise PathNotFoundError(
        f"no plan: policy search within {max_depth} moves at beam widths {list(beam_widths)}, then "
        + "; then ".join(reached)
    )


def _registry_policy(start, goal, protocol: str | None):
    """The shipped model the registry names for ``start``'s module count (``protocol=None``:
    ``paper`` from the paper's line, else ``general``, each falling back to the other)."""
    from msrs_torchrl.pretrained import _cached_policy, best_model, protocol_for_start

    start = _check_single(start, None, "start", origin=True)  # bad input first, then the model
    n = start.shape[0]
    _check_single(goal, n, "goal", origin=False)
    if protocol is None:
        preferred = protocol_for_start(start)
        fallback = "general" if preferred == "paper" else "paper"
        try:
            best_model(n, preferred)
            protocol = preferred
        except ValueError:
            try:
                best_model(n, fallback)
                protocol = fallback
            except ValueError:
                best_model(n, preferred)  # raises, naming the sizes served
    policy = _cached_policy(n, protocol, "cpu")
    return policy, policy.pretrained.file


def plan_with_details(start, goal, method: str = "auto", policy=None, protocol: str | None = None, **options) -> PlanResult:
    """:func:`plan`, with what produced the plan (:class:`PlanResult`)."""
    if method not in METHODS:
        raise ValueError(f"method must be one of {METHODS}, got {method!r}")
    shortcut = options.pop("shortcut", False)
    if not isinstance(shortcut, bool):
        raise ValueError(f"shortcut must be True or False, got {shortcut!r}")
    model = None
    if method in ("exact", "bounded"):
        policy = None
    elif policy is None:
        policy, model = _registry_policy(start, goal, protocol)
    began = time.perf_counter()
    certificate = None
    if method == "exact":
        unknown = set(options) - {"time_limit", "max_nodes", "max_depth"}
        if unknown:
            raise ValueError(f"method='exact' takes the options time_limit, max_nodes and max_depth, got {sorted(unknown)}")
        actions, certificate = _heuristic_search(start, goal, 1.0, options.get("time_limit"), options.get("max_nodes"))
        if options.get("max_depth") is not None and len(actions) > options["max_depth"]:
            raise PathNotFoundError(f"the goal is more than max_depth={options['max_depth']} moves away (the shortest plan has {len(actions)})")
        used = "exact"
    elif method == "bounded":
        unknown = set(options) - {"weight", "time_limit", "max_nodes"}
        if unknown:
            raise ValueError(f"method='bounded' takes the options weight, time_limit and max_nodes, got {sorted(unknown)}")
        weight = options.get("weight", 1.1)
        actions, certificate = _heuristic_search(start, goal, weight, options.get("time_limit"), options.get("max_nodes"))
        used = f"bounded (w = {weight:g})"
    elif method == "search":
        actions, used = policy_search(policy, start, goal, **options), f"search (beam {options.get('beam_width', 64)})"
    elif method == "auto":
        actions, used, certificate = _auto(start, goal, policy, **options)
    else:
        actions = policy_rollout(policy, start, goal, **{"max_steps": 64, **options})
        rule = "opening" if options.get("opening") else "guarded" if options.get("guarded") else None
        tries = options.get("tries", 1)
        rule = ", ".join(r for r in (rule, "sampled" if options.get("sampled") else None,
                                     f"best of {tries}" if tries > 1 else None) if r)
        used = f"rollout ({rule})" if rule else "rollout" if options.get("loop_free", True) else "rollout (greedy)"
    cut = None
    if shortcut and used != "exact":  # an optimal plan has nothing to cut
        start_t = _check_single(start, None, "start", origin=True)
        shortened = shortcut_plan(start_t, actions, _check_single(goal, start_t.shape[0], "goal", origin=False))
        cut = len(actions) - len(shortened)
        actions = shortened
        if certificate is not None:  # bounded's proof holds for a shorter plan too
            certificate = Certificate.of(len(actions), certificate.lower_bound)
    seconds = time.perf_counter() - began
    if certificate is None:  # a learned plan: its length against the lower bound on the optimum
        start_t = _check_single(start, None, "start", origin=True)
        bound = int(moves_lower_bound(start_t, _check_single(goal, start_t.shape[0], "goal", origin=False)))
        certificate = Certificate.of(len(actions), bound)
    return PlanResult(actions, method, used, used == "exact", model, seconds, certificate, cut)


def plan(start, goal, method: str = "auto", policy=None, protocol: str | None = None, **options) -> list[int]:
    """A valid list of global actions from ``start (n, 3)`` (module 0 at the origin) to
    ``goal`` (n cells containing the origin), by ``method``:

    * ``"auto"`` (the default): policy search with ``policy`` at each of ``beam_widths``
      (to 13 modules 512 then 4,096, above 64 then 256) up to ``max_depth`` moves (64, or the
      training horizon where longer: 160 at 20 modules), then, unless ``exact=False``,
      focal search within ``weight=1.1`` x the optimum, then A*, each within
      ``time_limit=120`` seconds;
    * ``"exact"``: an optimal plan by A* (:func:`~msrs_torchrl.planning.astar.astar_search`;
      options: ``time_limit``, ``max_nodes``, ``max_depth``; up to 13 modules);
    * ``"bounded"``: a plan within ``weight=1.1`` x the optimum, certified (focal search;
      options: ``weight``, ``time_limit``, ``max_nodes``);
    * ``"search"``: :func:`policy_search` with ``policy`` (options: ``beam_width=64``,
      ``max_depth=64``);
    * ``"rollout"``: :func:`policy_rollout` with ``policy`` (options: ``max_steps=64``,
      ``loop_free=True``, ``guarded=False``, ``opening=False``, ``sampled=False``, ``seed=0``,
      ``tries=1``: with ``sampled``, the first of that many drawn episodes to arrive).

    ``shortcut=True`` (every method but ``"exact"``): the plan shortened through its own
    configurations (:func:`~msrs_torchrl.planning.shortcut_plan`: where one move joins two
    configurations it passes through, what lies between is cut out), never longer;
    :class:`PlanResult`'s ``shortcut_cut`` says how many moves it cut.

    Without a ``policy`` the policy methods use the shipped model that
    :mod:`msrs_torchrl.pretrained` names for n modules under ``protocol`` (``"paper"`` or
    ``"general"``; None: ``"paper"`` from the paper's line, else ``"general"``, each falling back
    to the other), loaded once per process.

    Raises ``ValueError`` for bad input (a disconnected, overlapping or wrongly sized start or
    goal, non-numeric coordinates, a policy for another module count, no shipped model for n)
    and :class:`~msrs_torchrl.planning.PathNotFoundError` when the method finds no plan within
    its budget.
    """
    return plan_with_details(start, goal, method, policy, protocol, **options).actions
