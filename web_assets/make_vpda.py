"""Make the meshes of the VPDA drawn by the dashboard: ``python web_assets/make_vpda.py``.

The CompAct variable physical damping actuator of the paper (Fig. 1a), simplified: a motor
housing (held still in the experiments), a spring between the motor and the link, the friction
damper in parallel with it (a stack of plates clamped by piezo stacks), and the output link that
the hand moves. The joint axis is ``+z``; lengths are metres. The link turns about ``z`` through
the origin; everything else is fixed.

Writes binary STL files and ``vpda.json`` (parts, colours, which part turns with the joint) to
``web_assets/vpda/``. Colours are not in the STL files: the dashboard colours each part, and
recolours the damper plates with the normal force.
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import trimesh

OUT = Path(__file__).resolve().parent / "vpda"

# Level of detail. Headless Chromium renders WebGL in software (SwiftShader): there the frame
# time grows with the triangle count. With the 10,400 triangles of before, the dashboard's page
# made 17-31 % fewer frames a second than with 3,600-3,700 (two A/B runs in one page, 2026-12-24),
# and 2,200 gained little more; these are as few as keep the shapes round at the dashboard's size.
#: sides of the round parts (cylinders and the plates' rings)
SECTIONS = 32
#: sides of the spring's wire, and points along each of its turns
WIRE_SIDES, COIL_POINTS_PER_TURN = 6, 24
#: subdivisions of the link's knob (an icosphere: 320 triangles at 2)
KNOB_SUBDIVISIONS = 2

# heights along the axis (m)
Z_BASE, Z_MOTOR, Z_SPRING, Z_PLATES, Z_LINK = 0.0, 0.095, 0.14, 0.175, 0.195


def _cyl(radius: float, z0: float, z1: float, sections: int = SECTIONS) -> trimesh.Trimesh:
    m = trimesh.creation.cylinder(radius=radius, height=z1 - z0, sections=sections)
    m.apply_translation((0.0, 0.0, 0.5 * (z0 + z1)))
    return m


def _ring(r_in: float, r_out: float, z0: float, z1: float) -> trimesh.Trimesh:
    m = trimesh.creation.annulus(r_min=r_in, r_max=r_out, height=z1 - z0, sections=SECTIONS)
    m.apply_translation((0.0, 0.0, 0.5 * (z0 + z1)))
    return m


def _box(
    extents: tuple[float, float, float], center: tuple[float, float, float]
) -> trimesh.Trimesh:
    m = trimesh.creation.box(extents=extents)
    m.apply_translation(center)
    return m


def _tube(path: np.ndarray, radius: float, sides: int = WIRE_SIDES) -> trimesh.Trimesh:
    """A closed tube of ``radius`` swept along the polyline ``path`` (n, 3)."""
    tangent = np.gradient(path, axis=0)
    tangent /= np.linalg.norm(tangent, axis=1, keepdims=True)
    ref = np.array([0.0, 0.0, 1.0])
    normal = np.cross(tangent, ref)
    normal /= np.linalg.norm(normal, axis=1, keepdims=True)
    binormal = np.cross(tangent, normal)
    a = np.linspace(0.0, 2 * np.pi, sides, endpoint=False)
    ring = np.cos(a)[None, :, None] * normal[:, None] + np.sin(a)[None, :, None] * binormal[:, None]
    vertices = (path[:, None, :] + radius * ring).reshape(-1, 3)
    n = path.shape[0]
    i = np.arange(n - 1)[:, None] * sides
    j = np.arange(sides)[None, :]
    v00, v01 = i + j, i + (j + 1) % sides
    v10, v11 = v00 + sides, v01 + sides
    faces = np.concatenate(
        (np.stack((v00, v10, v11), -1).reshape(-1, 3), np.stack((v00, v11, v01), -1).reshape(-1, 3))
    )
    # end caps: a fan around each end's centre
    c0, c1 = len(vertices), len(vertices) + 1
    vertices = np.vstack((vertices, path[0], path[-1]))
    last = (n - 1) * sides
    caps = [(c0, (k + 1) % sides, k) for k in range(sides)]
    caps += [(c1, last + k, last + (k + 1) % sides) for k in range(sides)]
    mesh = trimesh.Trimesh(vertices, np.vstack((faces, caps)), process=True)
    mesh.fix_normals()
    return mesh


def housing() -> trimesh.Trimesh:
    """Motor housing with cooling fins, base plate and the fixed flange."""
    parts = [
        _box((0.17, 0.17, 0.012), (0.0, 0.0, Z_BASE - 0.006)),
        _cyl(0.05, Z_BASE, Z_MOTOR),
        _cyl(0.058, Z_MOTOR - 0.008, Z_MOTOR),
    ]
    for k in range(12):  # fins
        a = 2 * np.pi * k / 12
        fin = _box((0.012, 0.004, Z_MOTOR - 0.02), (0.0, 0.0, 0.5 * (Z_MOTOR - 0.005)))
        fin.apply_translation((0.055, 0.0, 0.0))
        fin.apply_transform(trimesh.transformations.rotation_matrix(a, (0, 0, 1)))
        parts.append(fin)
    for k in range(3):  # piezo stack posts, fixed to the housing, clamping the plates
        a = 2 * np.pi * (k + 0.5) / 3
        post = _box((0.012, 0.012, Z_PLATES - Z_MOTOR + 0.004), (0.0, 0.0, 0.0))
        post.apply_translation((0.071, 0.0, 0.5 * (Z_MOTOR + Z_PLATES + 0.004)))
        post.apply_transform(trimesh.transformations.rotation_matrix(a, (0, 0, 1)))
        parts.append(post)
    return trimesh.util.concatenate(parts)


def spring(turns: float = 4.5, radius: float = 0.034, wire: float = 0.0045) -> trimesh.Trimesh:
    """A coil spring between the motor flange and the damper."""
    n = int(turns * COIL_POINTS_PER_TURN)
    s = np.linspace(0.0, 1.0, n)
    path = np.column_stack(
        (
            radius * np.cos(2 * np.pi * turns * s),
            radius * np.sin(2 * np.pi * turns * s),
            Z_MOTOR + 0.006 + s * (Z_SPRING - Z_MOTOR - 0.012),
        )
    )
    coil = _tube(path, wire)
    return trimesh.util.concatenate([coil, _cyl(0.012, Z_MOTOR, Z_SPRING)])


def plates(count: int = 5) -> trimesh.Trimesh:
    """The friction damper: alternating plates, clamped by the piezo stacks."""
    parts = []
    pitch = (Z_PLATES - Z_SPRING) / count
    for k in range(count):
        z0 = Z_SPRING + k * pitch
        r = 0.066 if k % 2 == 0 else 0.06
        parts.append(_ring(0.014, r, z0 + 0.0008, z0 + pitch - 0.0008))
    for k in range(3):  # the piezo stacks' clamping pads
        a = 2 * np.pi * (k + 0.5) / 3
        pad = _box((0.016, 0.02, 0.008), (0.064, 0.0, Z_PLATES + 0.002))
        pad.apply_transform(trimesh.transformations.rotation_matrix(a, (0, 0, 1)))
        parts.append(pad)
    return trimesh.util.concatenate(parts)


def link(length: float = 0.24) -> trimesh.Trimesh:
    """The output link: hub, arm and handle, turning about +z through the origin."""
    zc = Z_LINK + 0.012
    arm = _box((length, 0.032, 0.016), (0.5 * length, 0.0, zc))
    knob = trimesh.creation.icosphere(subdivisions=KNOB_SUBDIVISIONS, radius=0.02)
    knob.apply_translation((length, 0.0, zc))
    handle = _cyl(0.012, zc, zc + 0.06, sections=SECTIONS // 2)
    handle.apply_translation((length, 0.0, 0.0))
    return trimesh.util.concatenate(
        [_cyl(0.03, Z_PLATES + 0.004, Z_LINK + 0.024), arm, knob, handle]
    )


PARTS = {
    "housing": (housing, (72, 82, 98), False),
    "spring": (spring, (214, 168, 52), False),
    "plates": (plates, (150, 156, 166), False),
    "link": (link, (206, 212, 222), True),
}


def main() -> None:
    OUT.mkdir(parents=True, exist_ok=True)
    manifest = {"axis": [0.0, 0.0, 1.0], "units": "m", "parts": []}
    for name, (make, color, turns) in PARTS.items():
        mesh = make()
        mesh.merge_vertices()
        path = OUT / f"{name}.stl"
        mesh.export(path)
        manifest["parts"].append(
            {"name": name, "file": path.name, "color": list(color), "turns_with_joint": turns}
        )
        print(f"{path}: {len(mesh.faces)} faces")
    lo = np.min([PARTS[n][0]().bounds[0] for n in PARTS], axis=0)
    hi = np.max([PARTS[n][0]().bounds[1] for n in PARTS], axis=0)
    manifest["bounds"] = [lo.round(4).tolist(), hi.round(4).tolist()]
    (OUT / "vpda.json").write_text(json.dumps(manifest, indent=2) + "\n")


if __name__ == "__main__":
    main()
