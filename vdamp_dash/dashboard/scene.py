"""The 3D view: the VPDA of ``web_assets/vpda/``, its link turning with the measured position.

The damper plates are coloured by the normal force (grey at 0 N, through amber, to red at
:data:`FORCE_FULL_SCALE`), and a label shows the force and the estimated damping.
"""

from __future__ import annotations

import json
import math
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import viser

from vdamp_dash.live.service import deferred_sigint

with deferred_sigint():  # its import catches a Ctrl-C and carries on
    import trimesh


def _assets() -> Path:
    """``web_assets/`` at the repository root (a checkout or an editable install), else the copy
    a wheel installs beside the package (``pyproject.toml`` ships it as package data)."""
    here = Path(__file__).resolve().parents[2] / "web_assets"
    if (here / "vpda" / "vpda.json").is_file():
        return here
    import importlib.util

    spec = importlib.util.find_spec("web_assets")
    if spec is not None and spec.submodule_search_locations:
        return Path(next(iter(spec.submodule_search_locations)))
    return here  # missing: build_scene's error names this path


ASSETS = _assets()
MODEL_DIR = ASSETS / "vpda"
#: normal force drawn as full red, N (the rig's F_max is 250 N; the paper tests up to 230 N)
FORCE_FULL_SCALE = 250.0

_COLD = np.array([150.0, 156.0, 166.0])  # the plates' own colour, at 0 N
_WARM = np.array([245.0, 166.0, 35.0])
_HOT = np.array([220.0, 40.0, 30.0])


def force_color(force: float) -> tuple[int, int, int]:
    """The plates' colour for a normal force ``force`` (N): grey, amber, red; NaN gives grey."""
    if not math.isfinite(force):
        return tuple(int(c) for c in _COLD)  # type: ignore[return-value]
    u = min(1.0, max(0.0, force / FORCE_FULL_SCALE))
    rgb = _COLD + (_WARM - _COLD) * (2 * u) if u < 0.5 else _WARM + (_HOT - _WARM) * (2 * u - 1)
    return tuple(int(round(c)) for c in rgb)  # type: ignore[return-value]


def z_rotation(angle: float) -> tuple[float, float, float, float]:
    """The quaternion (w, x, y, z) of a rotation by ``angle`` rad about +z."""
    return (math.cos(0.5 * angle), 0.0, 0.0, math.sin(0.5 * angle))


@dataclass
class VpdaScene:
    """Handles of the drawn VPDA; :meth:`update` moves and recolours it."""

    server: viser.ViserServer
    link: viser.FrameHandle
    plates: viser.MeshHandle
    label: viser.LabelHandle
    _angle: float = math.nan
    _color: tuple[int, int, int] | None = None
    _text: str = ""

    def update(self, position: float, normal_force: float) -> None:
        """Turn the link to ``position`` (rad), colour the plates by ``normal_force`` (N)."""
        if math.isfinite(position) and not abs(position - self._angle) < 2e-3:
            self.link.wxyz = z_rotation(position)
            self._angle = position
        # 5 N steps: the colour changes when the eye can tell
        color = force_color(round(normal_force / 5.0) * 5.0 if math.isfinite(normal_force) else 0.0)
        if color != self._color:
            self.plates.color = color
            self._color = color

    def update_label(self, normal_force: float, damping: float) -> None:
        """The text next to the model: normal force and estimated damping."""
        force = f"{normal_force:.0f} N" if math.isfinite(normal_force) else "–"
        damp = f"{damping:.2f} N m s/rad" if math.isfinite(damping) else "–"
        text = f"normal force {force}\nestimated damping {damp}"
        if text != self._text:
            self.label.text = text
            self._text = text


def load_parts(model_dir: Path = MODEL_DIR) -> list[tuple[dict, trimesh.Trimesh]]:
    """The parts listed in ``vpda.json`` with their meshes."""
    if not (model_dir / "vpda.json").is_file():
        raise FileNotFoundError(
            f"the dashboard's 3D model is missing: no {model_dir / 'vpda.json'} "
            "(web_assets/vpda of the vdamp repository; python web_assets/make_vpda.py makes it)"
        )
    manifest = json.loads((model_dir / "vpda.json").read_text())
    return [(p, trimesh.load_mesh(model_dir / p["file"])) for p in manifest["parts"]]


def build_scene(server: viser.ViserServer, model_dir: Path = MODEL_DIR) -> VpdaScene:
    """Draw the VPDA at the origin and frame it with the initial camera of every client.

    The scene is kept cheap to render (an ambient and one directional light instead of viser's
    default rig, no environment map, no shadows, no floor grid): a browser without a GPU
    renders WebGL in software. (The dashboard sends the scene's updates apart from the chart
    data, which the page then applies without waiting for a 3D frame; see
    ``Dashboard._refresh_loop``.)
    """
    scene = server.scene
    scene.set_up_direction("+z")
    scene.configure_environment_map(None)
    scene.configure_default_lights(False)
    scene.add_light_ambient("/lights/ambient", intensity=0.8)
    # a directional light shines from its position towards the origin
    scene.add_light_directional("/lights/key", intensity=2.0, position=(0.6, -1.0, 1.4))
    scene.add_light_directional("/lights/fill", intensity=0.6, position=(-1.0, 0.8, 0.4))
    link = scene.add_frame("/vpda/link", show_axes=False)
    plates = None
    for part, mesh in load_parts(model_dir):
        name = f"/vpda/link/{part['name']}" if part["turns_with_joint"] else f"/vpda/{part['name']}"
        handle = scene.add_mesh_simple(
            name,
            vertices=np.asarray(mesh.vertices, dtype=np.float32),
            faces=np.asarray(mesh.faces, dtype=np.uint32),
            color=tuple(part["color"]),
            material="toon5",
            flat_shading=False,
            cast_shadow=False,
            receive_shadow=False,
        )
        if part["name"] == "plates":
            plates = handle
    if plates is None:
        raise RuntimeError(f"{model_dir / 'vpda.json'}: no part named 'plates'")
    label = scene.add_label(
        "/vpda/label",
        "",
        position=(0.0, -0.11, 0.30),
        font_screen_scale=0.9,
        anchor="bottom-center",
    )
    server.initial_camera.position = (0.33, -0.40, 0.33)
    server.initial_camera.look_at = (0.07, 0.0, 0.12)
    return VpdaScene(server, link, plates, label)
