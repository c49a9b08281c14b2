"""A reconfiguration as one self-contained interactive HTML page: vanilla JavaScript on a
canvas, no network, no libraries. Drag to rotate, scroll to zoom; step through the moves with
the buttons, the slider or the arrow keys, or play them. Modules are shaded cubes (green on a
goal cell, blue off it, orange for the one that just moved, with a dashed outline where it came
from); empty goal cells are dashed red outlines. ``page.html#step=5`` opens at move 5.

After its script has run the page's ``<body>`` carries ``data-viewer="ready"``,
``data-moves`` (the number of moves) and ``data-step`` (the step shown), for tests.
"""

from __future__ import annotations

import html
import json
from pathlib import Path

__all__ = ["viewer_html", "write_viewer"]


def _cells(configuration) -> list[list[int]]:
    rows = configuration.tolist() if hasattr(configuration, "tolist") else configuration
    cells = [[int(v) for v in row] for row in rows]
    if not cells or any(len(c) != 3 for c in cells):
        raise ValueError("a configuration must be a non-empty list of [x, y, z] cells")
    return cells


def viewer_html(states, goal, actions=None, title: str = "reconfiguration", summary: str = "") -> str:
    """The page for ``states`` (the start, then the configuration after each move: ``(T + 1, n,
    3)``), the ``goal`` cells and the global ``actions`` (``48 i + k``: module i, move k)."""
    states = [_cells(s) for s in (states.tolist() if hasattr(states, "tolist") else states)]
    if not states:
        raise ValueError("states must hold at least the start")
    goal = _cells(goal)
    n = len(states[0])
    if any(len(s) != n for s in states) or len(goal) != n:
        raise ValueError("every state must have as many modules as the goal has cells")
    actions = [] if actions is None else [int(a) for a in (actions.tolist() if hasattr(actions, "tolist") else actions)]
    if len(actions) != len(states) - 1:
        raise ValueError(f"{len(states)} states need {len(states) - 1} actions, got {len(actions)}")
    data = json.dumps({"states": states, "goal": goal, "actions": actions}, separators=(",", ":"))
    data = data.replace("</", "<\\/")
    return (
        _PAGE.replace("__TITLE__", html.escape(title))
        .replace("__SUMMARY__", html.escape(summary))
        .replace("__DATA__", data)
        .replace("__SCRIPT__", _SCRIPT)
    )


def write_viewer(path, states, goal, actions=None, title: str = "reconfiguration", summary: str = "") -> Path:
    """Write :func:`viewer_html` to ``path``; returns it."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(viewer_html(states, goal, actions, title, summary), encoding="utf-8")
    return path


_PAGE = """<!doctype html>
<html lang="en">
<head>
<meta charset="utf-8">
<meta name="viewport" content="width=device-width, initial-scale=1">
<title>__TITLE__</title>
<style>
  html, body { margin: 0; height: 100%; }
  body { font: 14px/1.35 system-ui, -apple-system, "Segoe UI", Roboto, sans-serif; color: #222;
         background: #f4f5f7; display: flex; flex-direction: column; }
  header { padding: 8px 14px 4px; }
  header h1 { font-size: 16px; margin: 0; }
  header .summary { color: #555; font-size: 12.5px; }
  #stage { position: relative; flex: 1; min-height: 260px; margin: 4px 14px; background: #fff;
           border: 1px solid #d8dbe0; border-radius: 6px; overflow: hidden; }
  canvas { position: absolute; inset: 0; width: 100%; height: 100%; cursor: grab; touch-action: none; }
  canvas.dragging { cursor: grabbing; }
  #caption { position: absolute; left: 10px; top: 8px; font-size: 14px; pointer-events: none;
             background: rgba(255, 255, 255, 0.85); padding: 2px 6px; border-radius: 4px; }
  #hint { position: absolute; right: 10px; bottom: 6px; font-size: 11.5px; color: #888; pointer-events: none; }
  .controls { display: flex; gap: 6px; align-items: center; padding: 6px 14px; flex-wrap: wrap; }
  button { font: inherit; padding: 3px 10px; border: 1px solid #b9bec6; border-radius: 4px; background: #fff; cursor: pointer; }
  button:hover { background: #eef1f5; }
  button.on { background: #ffe6cc; border-color: #ff7f0e; }
  #slider { flex: 1; min-width: 140px; }
  #step { min-width: 92px; font-variant-numeric: tabular-nums; }
  .legend { display: flex; gap: 14px; flex-wrap: wrap; padding: 0 14px 8px; font-size: 12.5px; color: #444; }
  .swatch { display: inline-block; width: 12px; height: 12px; margin-right: 5px; vertical-align: -2px;
            border: 1px solid #333; }
  .swatch.goal { border: 1.5px dashed #c62828; background: transparent; }
  .swatch.ghost { border: 1.5px dashed #ff7f0e; background: transparent; }
</style>
</head>
<body data-viewer="loading">
<header>
  <h1>__TITLE__</h1>
  <div class="summary">__SUMMARY__</div>
</header>
<div id="stage">
  <canvas id="view" aria-label="3D view of the reconfiguration"></canvas>
  <div id="caption"></div>
  <div id="hint">drag: rotate &middot; wheel: zoom &middot; &larr; &rarr;: step &middot; space: play</div>
</div>
<div class="controls">
  <button id="first" title="the start (Home)">&laquo; start</button>
  <button id="prev" title="previous move (left arrow)">&lsaquo; prev</button>
  <button id="play" title="play the moves (space)">play</button>
  <button id="next" title="next move (right arrow)">next &rsaquo;</button>
  <button id="last" title="the goal (End)">end &raquo;</button>
  <input type="range" id="slider" min="0" max="0" value="0" step="1" aria-label="move">
  <span id="step"></span>
  <label><input type="checkbox" id="labels"> module numbers</label>
  <button id="reset" title="the initial view">reset view</button>
</div>
<div class="legend">
  <span><span class="swatch" style="background:#2ca02c"></span>module on a goal cell</span>
  <span><span class="swatch" style="background:#1f77b4"></span>module off the goal</span>
  <span><span class="swatch" style="background:#ff7f0e"></span>module that just moved</span>
  <span><span class="swatch ghost"></span>where it came from</span>
  <span><span class="swatch goal"></span>empty goal cell</span>
</div>
<script id="plan-data" type="application/json">__DATA__</script>
<script>
__SCRIPT__
</script>
</body>
</html>
"""

_SCRIPT = r"""
(function () {
  "use strict";
  const PLAN = JSON.parse(document.getElementById("plan-data").textContent);
  const states = PLAN.states, goal = PLAN.goal, actions = PLAN.actions;
  const n = states[0].length, T = actions.length;
  const COLORS = { on: [44, 160, 44], off: [31, 119, 180], moving: [255, 127, 14] };
  const DIRS = [[1, 0, 0], [-1, 0, 0], [0, 1, 0], [0, -1, 0], [0, 0, 1], [0, 0, -1]];
  const key = (c) => c[0] + "," + c[1] + "," + c[2];
  const goalKeys = new Set(goal.map(key));

  // The bounding box of everything ever shown, so the view does not jump between moves.
  const lo = [Infinity, Infinity, Infinity], hi = [-Infinity, -Infinity, -Infinity];
  for (const c of states.flat().concat(goal)) {
    for (let a = 0; a < 3; a++) { lo[a] = Math.min(lo[a], c[a]); hi[a] = Math.max(hi[a], c[a] + 1); }
  }
  const centre = [0, 1, 2].map((a) => (lo[a] + hi[a]) / 2);
  const radius = Math.max(1.2, 0.5 * Math.hypot(hi[0] - lo[0], hi[1] - lo[1], hi[2] - lo[2]));
  const corners = [];  // every cube corner ever shown: fits the initial view to the canvas
  for (const c of states.flat().concat(goal)) {
    for (const o of [[0, 0, 0], [1, 1, 1], [1, 0, 0], [0, 1, 1], [0, 1, 0], [1, 0, 1], [0, 0, 1], [1, 1, 0]]) {
      corners.push([c[0] + o[0], c[1] + o[1], c[2] + o[2]]);
    }
  }

  const INITIAL = { yaw: -0.95, pitch: 0.5, zoom: 1 };
  const view = Object.assign({}, INITIAL);
  let step = 0, shown = 0, tween = null, timer = null;

  const canvas = document.getElementById("view");
  const ctx = canvas.getContext("2d");
  const caption = document.getElementById("caption");
  const slider = document.getElementById("slider");
  const stepText = document.getElementById("step");
  const playButton = document.getElementById("play");
  const labels = document.getElementById("labels");
  slider.max = String(T);

  function moverOf(t) {  // the module that moved to reach state t (null at the start)
    return t > 0 ? Math.floor(actions[t - 1] / 48) : null;
  }
  function displacementOf(t) {  // how the mover moved relative to the others (frame-free)
    const i = moverOf(t), j = i === 0 ? 1 : 0;
    const now = states[t], before = states[t - 1];
    return [0, 1, 2].map((a) => (now[i][a] - now[j][a]) - (before[i][a] - before[j][a]));
  }
  function describe(t) {
    if (t === 0) return "start";
    const k = actions[t - 1] % 48;
    let text = "move " + t + ": module " + moverOf(t) + " pivots " + (k < 24 ? "90\u00b0" : "180\u00b0");
    const d = displacementOf(t);
    text += " by (" + d.join(", ") + ")";
    return text;
  }
  function atGoal(t) {
    const cells = states[t];
    return cells.every((c) => goalKeys.has(key(c)));
  }

  // ------------------------------------------------------------------ projection
  let W = 0, H = 0, scale = 1, fit = 1;
  function fitScale() {  // the initial view's extent fills the canvas; a bounding sphere caps it
    const saved = Object.assign({}, view);
    Object.assign(view, INITIAL);
    let x = 0.5, z = 0.5;
    for (const p of corners) {
      const r = rotate([p[0] - centre[0], p[1] - centre[1], p[2] - centre[2]]);
      x = Math.max(x, Math.abs(r[0])); z = Math.max(z, Math.abs(r[2]));
    }
    Object.assign(view, saved);
    return Math.min(0.44 * W / x, 0.40 * H / z, 0.75 * Math.min(W, H) / radius);
  }
  function resize() {
    const dpr = window.devicePixelRatio || 1;
    W = canvas.clientWidth; H = canvas.clientHeight;
    fit = fitScale();
    canvas.width = Math.max(1, Math.round(W * dpr)); canvas.height = Math.max(1, Math.round(H * dpr));
    ctx.setTransform(dpr, 0, 0, dpr, 0, 0);
    draw();
  }
  function rotate(v) {  // world -> view: (x right, y into the screen, z up)
    const cy = Math.cos(view.yaw), sy = Math.sin(view.yaw), cp = Math.cos(view.pitch), sp = Math.sin(view.pitch);
    const x1 = cy * v[0] - sy * v[1], y1 = sy * v[0] + cy * v[1], z1 = v[2];
    return [x1, cp * y1 - sp * z1, sp * y1 + cp * z1];
  }
  function project(p) {
    const r = rotate([p[0] - centre[0], p[1] - centre[1], p[2] - centre[2]]);
    return [W / 2 + scale * r[0], H / 2 - scale * r[2], r[1]];
  }
  const LIGHT = (function () { const l = [-0.45, -0.75, 0.6], m = Math.hypot(l[0], l[1], l[2]); return l.map((v) => v / m); })();

  function faceCorners(cell, d) {
    const axis = d[0] ? 0 : d[1] ? 1 : 2, others = [0, 1, 2].filter((a) => a !== axis);
    const out = [];
    for (const [u, v] of [[0, 0], [1, 0], [1, 1], [0, 1]]) {
      const p = cell.slice();
      p[axis] += d[axis] > 0 ? 1 : 0; p[others[0]] += u; p[others[1]] += v;
      out.push(p);
    }
    return out;
  }
  const EDGES = (function () {
    const e = [];
    for (let a = 0; a < 3; a++) {
      const b = (a + 1) % 3, c = (a + 2) % 3;
      for (const [u, v] of [[0, 0], [1, 0], [0, 1], [1, 1]]) {
        const p = [0, 0, 0], q = [0, 0, 0];
        p[b] = q[b] = u; p[c] = q[c] = v; q[a] = 1;
        e.push([p, q]);
      }
    }
    return e;
  })();
  const add = (c, o) => [c[0] + o[0], c[1] + o[1], c[2] + o[2]];

  function shade(rgb, normal) {
    const r = rotate(normal);
    const lambert = Math.max(0, r[0] * LIGHT[0] + r[1] * LIGHT[1] + r[2] * LIGHT[2]);
    const f = 0.6 + 0.5 * lambert;
    return "rgb(" + rgb.map((v) => Math.min(255, Math.round(v * f))).join(",") + ")";
  }

  // ------------------------------------------------------------------ drawing
  function positionsAt() {  // module positions shown now (between two states while tweening)
    if (!tween) return { cells: states[shown], still: states[shown].map(() => true) };
    const a = states[tween.from], b = states[tween.to], u = tween.u;
    return {
      cells: a.map((c, i) => [0, 1, 2].map((k) => c[k] + (b[i][k] - c[k]) * u)),
      still: a.map((c, i) => key(c) === key(b[i])),
    };
  }

  function draw() {
    if (!W || !H) return;
    scale = view.zoom * fit;
    ctx.clearRect(0, 0, W, H);
    const t = tween ? tween.to : shown;
    const { cells, still } = positionsAt();
    const mover = moverOf(t);
    const occupied = new Set();
    cells.forEach((c, i) => { if (still[i]) occupied.add(key(c)); });
    // Painter's order by cell: for unit cubes on a grid under an orthographic view, drawing
    // cells back to front by their centre's depth is exact; within a cell, faces, then edges.
    const cellsToDraw = [];
    const reached = !tween && atGoal(t);
    const depthOf = (c) => project([c[0] + 0.5, c[1] + 0.5, c[2] + 0.5])[2];
    cells.forEach((c, i) => {
      const rgb = i === mover ? COLORS.moving : (still[i] && goalKeys.has(key(c)) ? COLORS.on : COLORS.off);
      const faces = [];
      for (const d of DIRS) {
        if (still[i] && occupied.has(key(add(c, d)))) continue;  // hidden between two modules
        if (rotate(d)[1] >= -1e-9) continue;                      // faces away from the viewer
        faces.push({ pts: faceCorners(c, d).map(project), fill: shade(rgb, d) });
      }
      cellsToDraw.push({ depth: depthOf(c), faces, edges: null });
    });
    const outline = (cell, color, dash) => {
      const edges = EDGES.map(([p, q]) => [project(add(cell, p)), project(add(cell, q))]);
      cellsToDraw.push({ depth: depthOf(cell), faces: [], edges, color, dash });
    };
    for (const g of goal) {
      if (cells.some((c) => key(c) === key(g))) continue;  // a module sits on it
      outline(g, "rgba(198, 40, 40, 0.95)", [5, 4]);
    }
    if (mover !== null && !tween && T > 0) {
      const d = displacementOf(t), from = cells[mover].map((v, a) => v - d[a]);
      if (!occupied.has(key(from))) outline(from, "rgba(255, 127, 14, 0.95)", [3, 3]);
    }
    cellsToDraw.sort((p, q) => q.depth - p.depth);
    for (const item of cellsToDraw) {
      for (const f of item.faces) {
        ctx.beginPath();
        ctx.moveTo(f.pts[0][0], f.pts[0][1]);
        for (let k = 1; k < 4; k++) ctx.lineTo(f.pts[k][0], f.pts[k][1]);
        ctx.closePath();
        ctx.fillStyle = f.fill; ctx.fill();
        ctx.setLineDash([]); ctx.lineWidth = 1; ctx.strokeStyle = "rgba(20, 20, 20, 0.85)"; ctx.stroke();
      }
      if (item.edges) {
        ctx.beginPath();
        for (const [a, b] of item.edges) { ctx.moveTo(a[0], a[1]); ctx.lineTo(b[0], b[1]); }
        ctx.setLineDash(item.dash); ctx.lineWidth = 1.6; ctx.strokeStyle = item.color; ctx.stroke();
      }
    }
    ctx.setLineDash([]);
    if (labels.checked) {
      ctx.font = "bold 12px system-ui, sans-serif"; ctx.textAlign = "center"; ctx.textBaseline = "middle";
      cells.forEach((c, i) => {
        const p = project([c[0] + 0.5, c[1] + 0.5, c[2] + 0.5]);
        ctx.fillStyle = "rgba(255, 255, 255, 0.85)"; ctx.fillRect(p[0] - 9, p[1] - 8, 18, 16);
        ctx.fillStyle = "#111"; ctx.fillText(String(i), p[0], p[1]);
      });
    }
    drawAxes();
    caption.textContent = describe(t) + (reached ? " \u2014 goal reached" : "");
  }

  function drawAxes() {
    const o = [46, H - 40], names = ["x", "y", "z"], colors = ["#d62728", "#2ca02c", "#1f77b4"];
    ctx.font = "12px system-ui, sans-serif"; ctx.textAlign = "center"; ctx.textBaseline = "middle";
    for (let a = 0; a < 3; a++) {
      const v = [0, 0, 0]; v[a] = 1;
      const r = rotate(v), e = [o[0] + 26 * r[0], o[1] - 26 * r[2]];
      ctx.beginPath(); ctx.moveTo(o[0], o[1]); ctx.lineTo(e[0], e[1]);
      ctx.strokeStyle = colors[a]; ctx.lineWidth = 2; ctx.stroke();
      ctx.fillStyle = colors[a]; ctx.fillText(names[a], o[0] + 36 * r[0], o[1] - 36 * r[2]);
    }
  }

  // ------------------------------------------------------------------ stepping
  function show(t, animate) {
    t = Math.max(0, Math.min(T, t));
    if (t === step && !tween) { draw(); return; }
    const from = shown;
    step = t; slider.value = String(t);
    stepText.textContent = "step " + t + " / " + T;
    document.body.dataset.step = String(t);
    if (animate && Math.abs(t - from) === 1 && window.requestAnimationFrame) {
      const began = performance.now(), duration = 320;
      tween = { from, to: t, u: 0 };
      const frame = (now) => {
        if (!tween) return;
        tween.u = Math.min(1, (now - began) / duration);
        if (tween.u >= 1) { tween = null; shown = t; }
        draw();
        if (tween) requestAnimationFrame(frame);
      };
      requestAnimationFrame(frame);
    } else {
      tween = null; shown = t; draw();
    }
  }
  function stop() { if (timer) { clearInterval(timer); timer = null; } playButton.textContent = "play"; playButton.classList.remove("on"); }
  function play() {
    if (timer) { stop(); return; }
    if (step >= T) show(0, false);
    playButton.textContent = "pause"; playButton.classList.add("on");
    timer = setInterval(() => { if (step >= T) { stop(); return; } show(step + 1, true); }, 850);
  }

  document.getElementById("first").onclick = () => { stop(); show(0, false); };
  document.getElementById("prev").onclick = () => { stop(); show(step - 1, true); };
  document.getElementById("next").onclick = () => { stop(); show(step + 1, true); };
  document.getElementById("last").onclick = () => { stop(); show(T, false); };
  document.getElementById("reset").onclick = () => { Object.assign(view, INITIAL); draw(); };
  playButton.onclick = play;
  slider.oninput = () => { stop(); show(parseInt(slider.value, 10), false); };
  labels.onchange = draw;
  window.addEventListener("keydown", (e) => {
    if (e.target && e.target.tagName === "INPUT" && e.target.type === "range") return;
    if (e.key === "ArrowRight") { stop(); show(step + 1, true); }
    else if (e.key === "ArrowLeft") { stop(); show(step - 1, true); }
    else if (e.key === "Home") { stop(); show(0, false); }
    else if (e.key === "End") { stop(); show(T, false); }
    else if (e.key === " ") { e.preventDefault(); play(); }
    else return;
  });

  let drag = null;
  canvas.addEventListener("pointerdown", (e) => {
    drag = { x: e.clientX, y: e.clientY, yaw: view.yaw, pitch: view.pitch };
    canvas.setPointerCapture(e.pointerId); canvas.classList.add("dragging");
  });
  canvas.addEventListener("pointermove", (e) => {
    if (!drag) return;
    view.yaw = drag.yaw - (e.clientX - drag.x) * 0.01;
    view.pitch = Math.max(-1.55, Math.min(1.55, drag.pitch + (e.clientY - drag.y) * 0.01));
    draw();
  });
  const release = () => { drag = null; canvas.classList.remove("dragging"); };
  canvas.addEventListener("pointerup", release);
  canvas.addEventListener("pointercancel", release);
  canvas.addEventListener("wheel", (e) => {
    e.preventDefault();
    view.zoom = Math.max(0.3, Math.min(6, view.zoom * Math.exp(-e.deltaY * 0.0015)));
    draw();
  }, { passive: false });
  window.addEventListener("resize", resize);

  const match = /step=(\d+|end)/.exec(window.location.hash || "");
  const initial = match ? (match[1] === "end" ? T : parseInt(match[1], 10)) : 0;
  step = -1;
  document.body.dataset.moves = String(T);
  resize();
  show(initial, false);
  document.body.dataset.viewer = "ready";
})();
"""
