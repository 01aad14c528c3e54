"""``motion.html``: the arm moving along a run's measured motion, in 3-D, in one page.

The page is self-contained (plotly's JavaScript is written into it, no network at view
time) and opens in any browser. It plays the run the plant measured, not the plan:

- the arm, drawn from the URDF's visual boxes, cylinders and spheres (a URDF whose links
  are meshes shows its kinematic chain only), every part coloured by |τ|/τmax of the joint
  that moves it: green at rest, yellow at 0.8, red at the limit, dark red beyond;
- the kinematic chain (joint origins to the tool frame) and the tool's path;
- beside it, |τ|/τmax of every joint at that instant with the limit at 1;
- play buttons (at the motion's own speed, and four times slower), a time slider.

It plays once on opening, four times slower than the motion (a second-long motion is
otherwise over before the eye has found the arm).
"""

from __future__ import annotations

import html
import json
import os

import numpy as np

from topto.core.files import atomic_write_bytes

__all__ = ["MOTION_PAGE", "write_motion_page", "FRAME_STEP", "MAX_FRAMES"]

#: File name of the page in a run directory.
MOTION_PAGE = "motion.html"
#: Motion time between two frames of the page [s].
FRAME_STEP = 0.01
#: At most this many frames (a long motion is shown at a coarser step).
MAX_FRAMES = 300
#: |τ|/τmax at the top of the colour scale: beyond the limit is one dark red.
_RATIO_TOP = 1.2
_COLOURS = [[0.0, "#2ca02c"], [0.8 / _RATIO_TOP, "#ffd400"], [1.0 / _RATIO_TOP, "#d62728"], [1.0, "#5a0000"]]
#: How much slower than the motion the page plays when it opens.
_SLOW = 4


def write_motion_page(run_dir: str, summary: dict, registry=None) -> str | None:
    """Write ``motion.html`` for the last run on the plant of ``run_dir``; return its path
    (None: no run was measured yet, nothing to show)."""
    from topto.app.export import rebuild_robot
    from topto.app.figures import read_table, torque_ratios
    from topto.plugins import get_registry

    runs = summary.get("interactions") or []
    if not runs:
        return None
    k = runs[-1]["k"]
    measured = read_table(os.path.join(run_dir, "interactions", f"{k:03d}", "measurement.csv"))
    if measured is None or measured["t"].size == 0:
        return None
    robot = rebuild_robot(run_dir, summary, registry or get_registry())     # its joints are summary's
    names = list(summary["joint_names"])
    t = measured["t"]
    q = np.column_stack([measured[f"q_{j}"] for j in names])
    ratio = torque_ratios(measured, summary)
    # The frame step from the samples themselves: a replayed log may be sampled at another rate.
    picked = _frames(t, float(np.median(np.diff(t))) if t.size > 1 else FRAME_STEP)
    final = summary.get("final") or {}
    # Plotly reads its texts as a little HTML: < > & escaped, quotes left as they are.
    title = html.escape(quote=False, s=f"{summary['robot']} / {summary['path']} / {summary['plant']} — run {k}"
             f"{' (final)' if final.get('interactions') == k + 1 and 'T' in final else ''}, "
             f"T = {runs[-1]['T']:.4f} s, {runs[-1]['violations']} samples over a limit")
    page = _page(robot, [html.escape(n, quote=False) for n in names], t, q, ratio, picked, title)
    target = os.path.join(run_dir, MOTION_PAGE)
    atomic_write_bytes(target, page.encode("utf-8"))
    return target


def _frames(t: np.ndarray, period: float) -> np.ndarray:
    """Indices of the samples shown: one every :data:`FRAME_STEP`, the last one included."""
    stride = max(1, round(FRAME_STEP / period)) if period > 0 else 1
    stride = max(stride, int(np.ceil(t.size / MAX_FRAMES)))
    picked = np.arange(0, t.size, stride)
    return picked if picked[-1] == t.size - 1 else np.append(picked, t.size - 1)


# Geometry --------------------------------------------------------------------------------
def _unit_mesh(kind: str, size: tuple[float, ...]) -> tuple[np.ndarray, np.ndarray]:
    """Vertices ``(V, 3)`` [m] in the shape's frame and triangles ``(F, 3)`` of a primitive."""
    if kind == "box":
        corners = np.array([[x, y, z] for x in (-1, 1) for y in (-1, 1) for z in (-1, 1)], float) * size
        faces = [[0, 1, 3], [0, 3, 2], [4, 6, 7], [4, 7, 5], [0, 4, 5], [0, 5, 1],
                 [2, 3, 7], [2, 7, 6], [0, 2, 6], [0, 6, 4], [1, 5, 7], [1, 7, 3]]
        return corners, np.array(faces)
    if kind == "cylinder":
        n = 20
        a = np.linspace(0, 2 * np.pi, n, endpoint=False)
        r, h = size
        ring = np.column_stack([r * np.cos(a), r * np.sin(a)])
        verts = np.vstack([np.column_stack([ring, np.full(n, -h)]), np.column_stack([ring, np.full(n, h)]),
                           [[0, 0, -h], [0, 0, h]]])
        faces = []
        for i in range(n):
            j = (i + 1) % n
            faces += [[i, j, n + j], [i, n + j, n + i], [2 * n, j, i], [2 * n + 1, n + i, n + j]]
        return verts, np.array(faces)
    r = size[0]                                             # sphere
    lat, lon = np.linspace(0, np.pi, 9), np.linspace(0, 2 * np.pi, 13)[:-1]
    verts = np.array([[r * np.sin(u) * np.cos(v), r * np.sin(u) * np.sin(v), r * np.cos(u)] for u in lat for v in lon])
    m = lon.size
    faces = []
    for i in range(lat.size - 1):
        for j in range(m):
            a0, a1 = i * m + j, i * m + (j + 1) % m
            faces += [[a0, a1, a1 + m], [a0, a1 + m, a0 + m]]
    return verts, np.array(faces)


def _page(robot, names, t, q, ratio, picked, title) -> str:
    import plotly.graph_objects as go
    import plotly.io as pio
    from plotly.subplots import make_subplots

    shapes = robot.visual_shapes()
    meshes = [_unit_mesh(s.kind, s.size) for s in shapes]
    poses = np.array([robot.joint_placements(q[i]) for i in range(t.size)])          # (K, dof + 1, 4, 4)
    tool = poses[:, -1, :3, 3]
    base_pose = np.eye(4)

    def shape_at(i: int, s, verts: np.ndarray) -> np.ndarray:
        frame = base_pose if s.joint < 0 else poses[i, s.joint]
        world = frame @ s.placement
        return np.round(verts @ world[:3, :3].T + world[:3, 3], 4)

    def ratio_of(i: int, s) -> float:
        return 0.0 if s.joint < 0 else float(ratio[i, s.joint])

    def traces_at(i: int) -> list[dict]:
        # Plain dicts, not validated figure objects: the frames hold most of the page's data.
        out = []
        for s, (verts, _) in zip(shapes, meshes, strict=True):
            w = shape_at(i, s, verts)
            out.append({"type": "mesh3d", "x": w[:, 0].tolist(), "y": w[:, 1].tolist(), "z": w[:, 2].tolist(),
                        "intensity": [round(ratio_of(i, s), 3)] * len(w)})
        chain = np.round(np.vstack([[0.0, 0.0, 0.0], poses[i, :, :3, 3]]), 4)
        r = np.round(ratio[i], 3).tolist()
        out.append({"type": "scatter3d", "x": chain[:, 0].tolist(), "y": chain[:, 1].tolist(),
                    "z": chain[:, 2].tolist(), "marker": {"color": [0.0, *r, r[-1]]}})
        out.append({"type": "bar", "y": r, "marker": {"color": r}})
        return out

    fig = make_subplots(rows=1, cols=2, column_widths=[0.7, 0.3], horizontal_spacing=0.08,
                        specs=[[{"type": "scene"}, {"type": "xy"}]],
                        subplot_titles=("", "|τ|/τmax per joint (limit at 1)"))
    scale = {"colorscale": _COLOURS, "cmin": 0.0, "cmax": _RATIO_TOP}
    colourbar = {"title": {"text": "|τ|/τmax"}, "x": 0.62, "len": 0.7}
    first = traces_at(int(picked[0]))
    for n, (s, (_, faces)) in enumerate(zip(shapes, meshes, strict=True)):
        mesh = {key: v for key, v in first[n].items() if key != "type"}
        fig.add_trace(go.Mesh3d(**mesh, i=faces[:, 0], j=faces[:, 1], k=faces[:, 2], showscale=n == 0,
                                colorbar=colourbar,
                                name=("base" if s.joint < 0 else names[s.joint]), hoverinfo="name", **scale),
                      row=1, col=1)
    chain = first[len(shapes)]
    fig.add_trace(go.Scatter3d(x=chain["x"], y=chain["y"], z=chain["z"], mode="lines+markers",
                               line={"color": "#333333", "width": 4},
                               marker={"size": 5, "color": chain["marker"]["color"], **scale,
                                       # The scale's legend is here where no part is drawn (a mesh URDF).
                                       "showscale": not shapes, "colorbar": colourbar},
                               name="joints → tool", hoverinfo="name"), row=1, col=1)
    fig.add_trace(go.Scatter3d(x=tool[:, 0], y=tool[:, 1], z=tool[:, 2], mode="lines",
                               line={"color": "#1f77b4", "width": 3}, name="tool path (measured)",
                               hoverinfo="name"), row=1, col=1)
    bars = first[len(shapes) + 1]
    fig.add_trace(go.Bar(x=list(names), y=bars["y"], marker={"color": bars["y"], **scale, "line": {"width": 0}},
                         name="|τ|/τmax", showlegend=False, hovertemplate="%{x}: %{y:.3f}<extra></extra>"),
                  row=1, col=2)
    animated = [*range(len(shapes) + 1), len(shapes) + 2]                         # the tool path stays
    frames, steps = [], []
    for n, i in enumerate(picked):
        label = f"{t[i]:.3f}"
        worst = int(np.argmax(ratio[i]))
        # Named by their index: two frames 0.4 ms apart would share a time label, and plotly
        # keeps one frame per name. The slider's step shows the time.
        frames.append({"name": str(n), "data": traces_at(int(i)), "traces": animated,
                       "layout": {"title": {"text": f"{title}<br><sub>t = {label} s — highest |τ|/τmax "
                                                    f"{ratio[i, worst]:.3f} ({names[worst]})</sub>"}}})
        steps.append({"label": label, "method": "animate",
                      "args": [[str(n)], {"frame": {"duration": 0, "redraw": True}, "mode": "immediate"}]})
    step_ms = 1e3 * float(np.median(np.diff(t[picked]))) if picked.size > 1 else 10.0

    def play(factor: int) -> dict:
        return {"frame": {"duration": step_ms * factor, "redraw": True}, "transition": {"duration": 0},
                "mode": "immediate", "fromcurrent": True}

    fig.update_layout(
        title={"text": f"{title}<br><sub>t = {t[picked[0]]:.3f} s</sub>", "x": 0.02},
        scene={"aspectmode": "data", "xaxis_title": "x [m]", "yaxis_title": "y [m]", "zaxis_title": "z [m]",
               "camera": {"eye": {"x": 1.4, "y": -1.6, "z": 0.9}}},
        yaxis={"range": [0, max(_RATIO_TOP, float(ratio.max()) * 1.05)], "title": {"text": "|τ|/τmax"}},
        shapes=[{"type": "line", "xref": "x domain", "yref": "y", "x0": 0, "x1": 1, "y0": 1, "y1": 1,
                 "line": {"color": "black", "dash": "dot"}}],
        legend={"x": 0.0, "y": 0.0, "bgcolor": "rgba(255,255,255,0.6)"},
        margin={"l": 10, "r": 10, "t": 80, "b": 100}, height=680,
        updatemenus=[{"type": "buttons", "direction": "left", "x": 0.0, "y": 0.0, "xanchor": "left",
                      "yanchor": "top", "pad": {"t": 50, "r": 10},
                      "buttons": [{"label": "▶ play", "method": "animate", "args": [None, play(1)]},
                                  {"label": f"▶ {_SLOW}× slower", "method": "animate", "args": [None, play(_SLOW)]},
                                  {"label": "❚❚ pause", "method": "animate",
                                   "args": [[None], {"frame": {"duration": 0, "redraw": False},
                                                     "mode": "immediate"}]}]}],
        # The steps' labels are the times, shown above the slider; the 100-odd tick labels would overlap.
        sliders=[{"currentvalue": {"prefix": "t = ", "suffix": " s", "font": {"color": "#333333"}},
                  "font": {"color": "rgba(0,0,0,0)"}, "pad": {"t": 40}, "x": 0.3, "len": 0.4, "steps": steps}],
    )
    spec = fig.to_dict()
    spec["frames"] = frames
    page = pio.to_html(spec, validate=False, include_plotlyjs=True, full_html=True, auto_play=True,
                       animation_opts=play(_SLOW), div_id="topto-motion", config={"displaylogo": False})
    meta = html.escape(json.dumps({"frames": len(frames), "joints": list(names), "parts": len(shapes)}))
    return page.replace("<head>", f'<head><meta charset="utf-8"><title>{title}</title>'
                                  f'<meta name="topto-motion" content="{meta}">', 1)
