"""Visual meshes of boxes and cylinders with UVs in metres, shaped for TinyRenderer's cost (no PyBullet).

Each function returns ``(vertices, indices, uvs, normals)`` as lists, ready for
``pybullet.createVisualShape(GEOM_MESH, ...)``.
"""

from __future__ import annotations

import math

import numpy as np

CYLINDER_SEGMENTS = 24  # sides of a cylinder's mesh
# a room face is cut into tiles of about this size (see box_mesh's only_face)
ROOM_TILE_M = 1.0


def box_mesh(half: np.ndarray, tile_m: float, origin: np.ndarray, only_face: tuple[int, float] | None = None):
    """Vertices/indices/uvs/normals of a box with UVs in metres / tile_m.

    ``only_face = (axis, sign)`` keeps the one face whose normal is
    ``sign`` along ``axis``: a room's walls are only ever seen from inside,
    and TinyRenderer's cost is dominated by big triangles it rasterises
    for nothing (4 wall boxes took ~3.8 of ~6 ms per 160x160 frame).

    ``origin`` (world position of the box centre, in the box's axes) offsets
    the UVs so neighbouring boxes' patterns run on continuously.
    """
    v, idx, uv, nr = box_mesh_arrays(half, tile_m, origin, only_face)
    return v.tolist(), idx.tolist(), uv.tolist(), nr.tolist()


def box_mesh_arrays(half: np.ndarray, tile_m: float, origin: np.ndarray, only_face: tuple[int, float] | None = None):
    """``box_mesh`` as arrays: vertices (N, 3), indices (M,), uvs (N, 2), normals (N, 3), the same numbers.

    Each face's tiles are computed at once; every element is the same IEEE operation as one
    vertex at a time (0.44 ms a box against 1.12 ms for the loop, random boxes, this 2-core VM)."""
    half = np.asarray(half, dtype=float)
    origin = np.asarray(origin, dtype=float)
    verts, uvs, normals, idx = [], [], [], []
    count = 0
    for axis in range(3):
        for sign in (1.0, -1.0):
            if only_face is not None and (axis, sign) != only_face:
                continue
            a, b = [i for i in range(3) if i != axis]
            # ordered so (ea x eb) points along +axis*sign: counter-clockwise seen from outside
            ea = np.zeros(3)
            eb = np.zeros(3)
            ea[a] = 1.0
            eb[b] = 1.0
            if np.dot(np.cross(ea, eb), np.eye(3)[axis] * sign) < 0:
                ea, eb = eb, ea
            n = np.zeros(3)
            n[axis] = sign
            centre = n * half
            ha = half[int(np.argmax(np.abs(ea)))]
            hb = half[int(np.argmax(np.abs(eb)))]
            # a room face is cut into ~1 m tiles: TinyRenderer is faster on many small
            # triangles than on a few that reach behind the camera (~0.4 ms per wall)
            na = max(1, math.ceil(2 * ha / ROOM_TILE_M)) if only_face is not None else 1
            nb = max(1, math.ceil(2 * hb / ROOM_TILE_M)) if only_face is not None else 1
            # tiles in (ia, ib) order, each tile's corners in (0, 0), (1, 0), (1, 1), (0, 1) order
            ia, ib = np.divmod(np.arange(na * nb), nb)
            ka = np.array([0, 1, 1, 0])
            kb = np.array([0, 0, 1, 1])
            sa = -1.0 + 2.0 * (ia[:, None] + ka).ravel() / na
            sb = -1.0 + 2.0 * (ib[:, None] + kb).ravel() / nb
            v = centre + (sa * ha)[:, None] * ea + (sb * hb)[:, None] * eb
            w = v + origin
            # w . ea term by term: with one unit component the sum is that product exactly, as np.dot's
            ua = w[:, 0] * ea[0] + w[:, 1] * ea[1] + w[:, 2] * ea[2]
            ub = w[:, 0] * eb[0] + w[:, 1] * eb[1] + w[:, 2] * eb[2]
            verts.append(v)
            uvs.append(np.column_stack([ua / tile_m, ub / tile_m]))
            normals.append(np.broadcast_to(n, v.shape))
            base = count + 4 * np.arange(na * nb)
            idx.append((base[:, None] + np.array([0, 1, 2, 0, 2, 3])).ravel())
            count += len(v)
    return (np.concatenate(verts), np.concatenate(idx), np.concatenate(uvs), np.concatenate(normals))


def cylinder_mesh(radius: float, height: float, tile_m: float, segments: int = CYLINDER_SEGMENTS):
    verts, uvs, normals, idx = [], [], [], []
    h2 = height / 2
    for i in range(segments + 1):  # side; the seam column is duplicated for its UVs
        a = 2 * math.pi * i / segments
        c, s = math.cos(a), math.sin(a)
        for z in (-h2, h2):
            verts.append([radius * c, radius * s, z])
            uvs.append([radius * a / tile_m, (z + h2) / tile_m])
            normals.append([c, s, 0.0])
    for i in range(segments):
        b0, b1 = 2 * i, 2 * (i + 1)
        idx += [b0, b1, b1 + 1, b0, b1 + 1, b0 + 1]
    for z, nz in ((h2, 1.0), (-h2, -1.0)):  # caps
        centre = len(verts)
        verts.append([0.0, 0.0, z])
        uvs.append([0.0, 0.0])
        normals.append([0.0, 0.0, nz])
        for i in range(segments):
            a = 2 * math.pi * i / segments
            verts.append([radius * math.cos(a), radius * math.sin(a), z])
            uvs.append([radius * math.cos(a) / tile_m, radius * math.sin(a) / tile_m])
            normals.append([0.0, 0.0, nz])
        for i in range(segments):
            j0 = centre + 1 + i
            j1 = centre + 1 + (i + 1) % segments
            idx += [centre, j0, j1] if nz > 0 else [centre, j1, j0]
    return verts, idx, uvs, normals
