"""Reconfigurations step by step as 3D cubes (the paper's figure 7) and as an animated GIF."""

from __future__ import annotations

import math
from pathlib import Path

import matplotlib
import matplotlib.pyplot as plt
import numpy as np
from matplotlib.patches import Patch
from mpl_toolkits.mplot3d.art3d import Poly3DCollection

from msrs_torchrl.figures.style import save_figure

# --------------------------------------------------------------------------- 3D cubes

_MODULE_ON_GOAL = "#2ca02c"
_MODULE_OFF_GOAL = "#1f77b4"
_MODULE_MOVING = "#ff7f0e"
_GOAL_EMPTY = (0.84, 0.15, 0.16, 0.14)
_GOAL_EDGE = (0.70, 0.05, 0.05, 0.9)
_DIRECTIONS = [(1, 0, 0), (-1, 0, 0), (0, 1, 0), (0, -1, 0), (0, 0, 1), (0, 0, -1)]


def _face(cell, direction) -> list[tuple[float, float, float]]:
    """The unit square of ``cell``'s cube (spanning [c, c + 1]) facing ``direction``."""
    x, y, z = cell
    axis = next(i for i in range(3) if direction[i])
    offset = 1 if direction[axis] > 0 else 0
    others = [i for i in range(3) if i != axis]
    corners = []
    for a, b in ((0, 0), (1, 0), (1, 1), (0, 1)):
        point = [x, y, z]
        point[axis] += offset
        point[others[0]] += a
        point[others[1]] += b
        corners.append(tuple(float(v) for v in point))
    return corners


def _as_cells(configuration) -> list[tuple[int, int, int]]:
    array = np.asarray(configuration.tolist() if hasattr(configuration, "tolist") else configuration)
    if array.ndim != 2 or array.shape[1] != 3:
        raise ValueError(f"a configuration must be a list of [x, y, z] cells, got shape {array.shape}")
    return [tuple(int(v) for v in row) for row in array]


def _moving_modules(states: list[list[tuple]], actions) -> list[int | None]:
    """Per state: the module that moved to reach it (None for the start / a no-op).

    From ``actions`` (``i * 48 + k``) when given, else inferred: the one module whose cell
    changed, or module 0 when every other module shifted by the same vector (re-centring)."""
    n = len(states[0])
    out: list[int | None] = [None]
    for t in range(1, len(states)):
        if actions is not None and t - 1 < len(actions) and 0 <= int(actions[t - 1]) < 48 * n:
            out.append(int(actions[t - 1]) // 48 if states[t] != states[t - 1] else None)
            continue
        changed = [i for i in range(n) if states[t][i] != states[t - 1][i]]
        if not changed:
            out.append(None)
        elif len(changed) == 1:
            out.append(changed[0])
        else:
            out.append(0)
    return out


def _limits(states, goal):
    cells = np.array([c for s in states for c in s] + list(goal))
    lo, hi = cells.min(0), cells.max(0) + 1
    centre = (lo + hi) / 2
    half = max((hi - lo).max() / 2, 1.0) + 0.25
    return [(centre[i] - half, centre[i] + half) for i in range(3)], lo, hi


def _draw_state(ax, cells, goal, moving, limits, lo, hi, title=None):
    occupied = set(cells)
    goal_set = set(goal)
    # One collection for every face, so mplot3d depth-sorts them all together (it reorders
    # face and edge colours with the polygons, but not per-face line styles or widths).
    polygons, faces, edges = [], [], []
    for index, cell in enumerate(cells):
        if index == moving:
            color = _MODULE_MOVING
        elif cell in goal_set:
            color = _MODULE_ON_GOAL
        else:
            color = _MODULE_OFF_GOAL
        for d in _DIRECTIONS:
            if (cell[0] + d[0], cell[1] + d[1], cell[2] + d[2]) in occupied:
                continue  # hidden between two modules
            polygons.append(_face(cell, d))
            faces.append(matplotlib.colors.to_rgba(color, 1.0))
            edges.append((0, 0, 0, 1))
    for cell in goal_set - occupied:
        for d in _DIRECTIONS:
            polygons.append(_face(cell, d))
            faces.append(_GOAL_EMPTY)
            edges.append(_GOAL_EDGE)
    collection = Poly3DCollection(polygons, facecolors=faces, edgecolors=edges, linewidths=0.9)
    ax.add_collection3d(collection)
    ax.set_xlim(*limits[0])
    ax.set_ylim(*limits[1])
    ax.set_zlim(*limits[2])
    ax.set_box_aspect((1, 1, 1), zoom=1.1)
    for axis, (a, b) in zip((ax.xaxis, ax.yaxis, ax.zaxis), zip(lo, hi)):
        ticks = np.arange(a, b) + 0.5  # cube centres, labelled with their cell coordinate
        axis.set_ticks(ticks)
        axis.set_ticklabels([str(int(t - 0.5)) for t in ticks])
    ax.set_xlabel("x", labelpad=-8)
    ax.set_ylabel("y", labelpad=-8)
    ax.set_zlabel("z", labelpad=-8)
    ax.tick_params(labelsize=7, pad=-2)
    ax.view_init(elev=24, azim=-58)
    if title:
        ax.set_title(title, fontsize=9)


def _legend_handles():
    return [
        Patch(facecolor=_MODULE_ON_GOAL, edgecolor="black", label="module on a goal cell"),
        Patch(facecolor=_MODULE_OFF_GOAL, edgecolor="black", label="module off the goal"),
        Patch(facecolor=_MODULE_MOVING, edgecolor="black", label="module that just moved"),
        Patch(facecolor=_GOAL_EMPTY, edgecolor=_GOAL_EDGE, label="empty goal cell (translucent)"),
    ]


def _step_titles(states, goal, moving, actions):
    goal_key = sorted(goal)
    titles = []
    for t, state in enumerate(states):
        done = sorted(state) == goal_key
        if t == 0:
            text = "start"
        else:
            text = f"step {t}"
            if moving[t] is not None:
                move = int(actions[t - 1]) % 48 if actions is not None and t - 1 < len(actions) else None
                angle = "" if move is None else (" 90°" if move < 24 else " 180°")
                text += f": module {moving[t]}{angle}"
            else:
                text += ": no-op"
        if done:
            text += " (goal)"
        titles.append(text)
    return titles


def _prepare(states, goal, actions):
    states = [_as_cells(s) for s in (states.tolist() if hasattr(states, "tolist") else states)]
    if not states:
        raise ValueError("states must hold at least one configuration")
    goal = _as_cells(goal)
    if any(len(s) != len(goal) for s in states):
        raise ValueError("every state must have as many modules as the goal has cells")
    if actions is not None:
        actions = [int(a) for a in (actions.tolist() if hasattr(actions, "tolist") else actions)]
        actions = [a for a in actions if a >= 0]
    moving = _moving_modules(states, actions)
    return states, goal, actions, moving


def plot_reconfiguration(
    states,
    goal,
    out_path="reconfiguration.png",
    actions=None,
    title: str | None = None,
    columns: int | None = None,
) -> Path:
    """A reconfiguration step by step as 3D cubes, one panel per configuration.

    ``states``: the configurations visited ``(T + 1, n, 3)`` (module 0's frame, e.g. from
    :func:`msrs_torchrl.evaluation.replay_states`); ``goal``: its ``n`` goal cells;
    ``actions``: the global actions taken (optional; names the moving module and the angle,
    otherwise the mover is inferred). Modules are solid cubes (green on a goal cell, blue
    off it, orange for the one that just moved); empty goal cells are translucent red with
    dark red edges. Returns the written path.
    """
    states, goal, actions, moving = _prepare(states, goal, actions)
    count = len(states)
    cols = columns or min(count, 5)
    rows = math.ceil(count / cols)
    top, bottom = (0.55 if title else 0.1), 0.45  # inches for the title and the legend
    height = 3.3 * rows + top + bottom
    fig = plt.figure(figsize=(3.3 * cols, height))
    limits, lo, hi = _limits(states, goal)
    titles = _step_titles(states, goal, moving, actions)
    for t, state in enumerate(states):
        ax = fig.add_subplot(rows, cols, t + 1, projection="3d")
        _draw_state(ax, state, goal, moving[t], limits, lo, hi, titles[t])
    fig.legend(handles=_legend_handles(), loc="lower center", ncol=4, frameon=False, fontsize=8)
    if title:
        fig.suptitle(title, fontsize=11)
    fig.subplots_adjust(left=0.02, right=0.98, top=1 - top / height, bottom=bottom / height,
                        wspace=0.12, hspace=0.12)
    return save_figure(fig, out_path)


def animate_reconfiguration(
    states,
    goal,
    out_path_gif="reconfiguration.gif",
    actions=None,
    title: str | None = None,
    fps: float = 1.5,
    hold_last: int = 2,
) -> Path:
    """The same reconfiguration as an animated GIF (matplotlib's ``PillowWriter``), one frame
    per configuration, the last held for ``hold_last`` extra frames."""
    from matplotlib.animation import FuncAnimation, PillowWriter

    states, goal, actions, moving = _prepare(states, goal, actions)
    limits, lo, hi = _limits(states, goal)
    titles = _step_titles(states, goal, moving, actions)
    fig = plt.figure(figsize=(4.6, 5.0))
    ax = fig.add_subplot(projection="3d")
    fig.legend(handles=_legend_handles(), loc="lower center", ncol=2, frameon=False, fontsize=7)
    if title:
        fig.suptitle(title, fontsize=10)
    fig.subplots_adjust(left=0.0, right=1.0, top=0.9, bottom=0.1)
    frames = list(range(len(states))) + [len(states) - 1] * max(hold_last, 0)

    def draw(t):
        ax.cla()
        _draw_state(ax, states[t], goal, moving[t], limits, lo, hi, titles[t])
        return []

    animation = FuncAnimation(fig, draw, frames=frames, blit=False)
    out_path_gif = Path(out_path_gif)
    out_path_gif.parent.mkdir(parents=True, exist_ok=True)
    animation.save(out_path_gif, writer=PillowWriter(fps=fps), dpi=100)
    plt.close(fig)
    return out_path_gif


# --------------------------------------------------------------------------- evaluation summary

