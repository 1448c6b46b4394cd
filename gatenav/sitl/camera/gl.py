"""GLRenderer: the world drawn with OpenGL 3.3 (``moderngl``) in a headless EGL context.

``GLRenderer`` is the ``"gl"`` renderer (``registry``): the same world description as TinyRenderer
(``tiny``, the reference) -- the same meshes (``gatenav.sitl.world.meshes``), the same textures
and UVs (``textures.texture_pixels``: the PNGs' pixels), the same body ids (the builder's order) -- drawn with a
shader that reproduces TinyRenderer's (bullet3 examples/TinyRenderer/TinyRenderer.cpp,
``Shader::fragment``):

* the surface colour is the texel, nearest, at ``(int(frac(u) W), int(frac(v) H))`` of the texture
  flipped vertically (``Model::diffuse``, ``setDiffuseTextureFromData``), times the shape's
  colour, truncated to a byte (``TGAColor::operator[]`` is ``unsigned char&``); white without a
  texture;
* each channel is ``min(int(ambient c + shadow (diffuse max(0, n.l) + specular s) c light), 255)``
  with ``s = max(r_z, 0)^2`` (``r`` the light reflected about ``n``; 2 is ``Model::specular``
  without a specular map) and ``l`` the normalised light direction;
* back faces (counter-clockwise seen from outside) are culled, a nearer-or-equal fragment wins
  (TinyRenderer skips only a strictly nearer z), nothing hit is white and body -1;
* grey is ``rgb_to_grey`` of those channels, computed in the shader (exactly: integer-valued floats);
* a flat face's light is computed once per vertex (its normals are all the face's), a smooth
  surface's per fragment from the interpolated normal, as TinyRenderer does everywhere;
* an untextured cylinder is the polyhedron TinyRenderer makes of a GEOM_CYLINDER
  (``_primitive_cylinder_mesh``); every other body is the mesh ``build_world`` gives PyBullet.

Pixel geometry: ``projection`` puts pixel column k's centre (window x = k + 1/2) where
``project_points`` puts u = k, and row r at window y = r + 1/2 (read back without a flip), which
are TinyRenderer's sample positions too, so the two rasterise the same edges; they differ only on
pixels whose centre lies on an edge (the fill rules differ) and by float rounding (tests/test_renderer_gl.py
measures both). Shadows (``shadows=True``) use a shadow map from TinyRenderer's light camera
(``lookat(direction * distance, origin, z up)`` with the camera's own projection and image size),
darkening the direct light to 0.8 where the map is nearer (its test, ``depth < map + 0.05`` in
clip z, is TinyRenderer's own), so shadows fall where TinyRenderer's do to about a pixel.

Without ``moderngl`` or without an EGL display the constructor raises ``registry.RendererUnavailable``;
``registry.make_renderer`` then draws with "tiny" and says so in one line. On this CPU machine EGL is
Mesa's llvmpipe; on a GPU machine the same code runs on the GPU (EGL device 0, glcontext's default;
``GLRenderer.device`` names it). Depth is not read back: the ``Renderer`` interface returns grey and
body ids only.
"""

from __future__ import annotations

import math
import os

import numpy as np

from gatenav.hal.types import CameraIntrinsics
from gatenav.sitl.world import WorldSpec
from gatenav.sitl.world.walk import walk_world
from gatenav.sitl.world.meshes import box_mesh_arrays, cylinder_mesh
from gatenav.sitl.world.textures import TEXTURE_PX, texture_name, texture_pixels, texture_tile_m

from .registry import RendererUnavailable
from .renderer import DEFAULT_LIGHTING, FAR_M, NEAR_M, Lighting, Renderer

# An untextured GEOM_CYLINDER is drawn by TinyRenderer as btShapeHull's hull of a 32-sided prism
# (bullet3 TinyRendererVisualShapeConverter.cpp, convertURDFToVisualShapeInternal: numSteps = 32):
# the support points in btShapeHull's 42 sample directions (btShapeHull.cpp, sUnitSpherePoints),
# each vertex's normal its normalised position (so the sides shade from up at the top to down at the
# bottom). Reproduced by ``_primitive_cylinder_mesh``.
PRIMITIVE_CYLINDER_SEGMENTS = 32
MARGIN_M = 0.001  # cylZShape->setMargin(0.001) in the same function
_UNIT_SPHERE_42 = np.array([
    (0.000000, -0.000000, -1.000000), (0.723608, -0.525725, -0.447219), (-0.276388, -0.850649, -0.447219),
    (-0.894426, -0.000000, -0.447216), (-0.276388, 0.850649, -0.447220), (0.723608, 0.525725, -0.447219),
    (0.276388, -0.850649, 0.447220), (-0.723608, -0.525725, 0.447219), (-0.723608, 0.525725, 0.447219),
    (0.276388, 0.850649, 0.447219), (0.894426, 0.000000, 0.447216), (-0.000000, 0.000000, 1.000000),
    (0.425323, -0.309011, -0.850654), (-0.162456, -0.499995, -0.850654), (0.262869, -0.809012, -0.525738),
    (0.425323, 0.309011, -0.850654), (0.850648, -0.000000, -0.525736), (-0.525730, -0.000000, -0.850652),
    (-0.688190, -0.499997, -0.525736), (-0.162456, 0.499995, -0.850654), (-0.688190, 0.499997, -0.525736),
    (0.262869, 0.809012, -0.525738), (0.951058, 0.309013, 0.000000), (0.951058, -0.309013, 0.000000),
    (0.587786, -0.809017, 0.000000), (0.000000, -1.000000, 0.000000), (-0.587786, -0.809017, 0.000000),
    (-0.951058, -0.309013, -0.000000), (-0.951058, 0.309013, -0.000000), (-0.587786, 0.809017, -0.000000),
    (-0.000000, 1.000000, -0.000000), (0.587786, 0.809017, -0.000000), (0.688190, -0.499997, 0.525736),
    (-0.262869, -0.809012, 0.525738), (-0.850648, 0.000000, 0.525736), (-0.262869, 0.809012, 0.525738),
    (0.688190, 0.499997, 0.525736), (0.525730, 0.000000, 0.850652), (0.162456, -0.499995, 0.850654),
    (-0.425323, -0.309011, 0.850654), (-0.425323, 0.309011, 0.850654), (0.162456, 0.499995, 0.850654),
])


def _primitive_cylinder_mesh(radius: float, height: float):
    """TinyRenderer's mesh of an untextured GEOM_CYLINDER (see ``_UNIT_SPHERE_42``), as
    ``meshes.cylinder_mesh`` returns one: the hull of the prism's support points (the first of
    equal ones, as btVector3::maxDot keeps), its sides between the two rings and its two caps."""
    n = PRIMITIVE_CYLINDER_SEGMENTS
    a = 2.0 * math.pi * (np.arange(n, dtype=np.float32) / np.float32(n)).astype(float)
    ring = np.column_stack([radius * np.sin(a), radius * np.cos(a)])
    pts = np.zeros((2 * n, 3))  # vertex 2i on the top ring, 2i + 1 below it (the converter's order)
    pts[0::2, :2] = pts[1::2, :2] = ring
    pts[0::2, 2], pts[1::2, 2] = height / 2, -height / 2
    d = _UNIT_SPHERE_42
    dots = pts[:, 0:1] * d[:, 0] + pts[:, 1:2] * d[:, 1] + pts[:, 2:3] * d[:, 2]  # (2n, 42), in C's order
    best = np.argmax(dots, axis=0)  # the first of equal maxima
    chosen = sorted(set(best.tolist()))
    # localGetSupportingVertex adds the shape's margin (0.001 m, setMargin in the converter) along the
    # direction; HullLibrary merges the copies of a vertex: moved along the first direction that found it
    for i in chosen:
        k = int(np.flatnonzero(best == i)[0])
        pts[i] = pts[i] + MARGIN_M * d[k] / np.linalg.norm(d[k])
    phi = {i: float(math.pi / 2 - a[i // 2]) % (2 * math.pi) for i in chosen}  # x = r sin a, y = r cos a
    top = sorted((i for i in chosen if i % 2 == 0), key=phi.get)  # counter-clockwise from above
    bottom = sorted((i for i in chosen if i % 2 == 1), key=phi.get)

    def edges(ring_ids):
        out = []
        for k, i in enumerate(ring_ids):
            j = ring_ids[(k + 1) % len(ring_ids)]
            mid = phi[i] + ((phi[j] - phi[i]) % (2 * math.pi)) / 2  # the edge's outward normal
            out.append((mid % (2 * math.pi), i, j))
        return out

    def support(ring_ids, psi):
        return max(ring_ids, key=lambda i: math.cos(phi[i] - psi))

    tris = []
    events = sorted([(psi, 0, i, j) for psi, i, j in edges(top)] + [(psi, 1, i, j) for psi, i, j in edges(bottom)])
    start = events[0][0] - 1e-9
    cur = [support(top, start), support(bottom, start)]
    # sweep the horizontal direction: each ring edge's face has the other ring's support vertex
    for _, side, i, j in events:
        tris.append((i, j, cur[1 - side]))
        cur[side] = j
    for ring_ids in (top, bottom):
        tris += [(ring_ids[0], ring_ids[k], ring_ids[k + 1]) for k in range(1, len(ring_ids) - 1)]
    idx = []
    for tri in tris:  # counter-clockwise seen from outside (the hull holds the origin)
        p0, p1, p2 = pts[list(tri)]
        if np.dot(np.cross(p1 - p0, p2 - p0), p0 + p1 + p2) < 0:
            tri = (tri[0], tri[2], tri[1])
        idx += list(tri)
    normals = pts / np.linalg.norm(pts, axis=1, keepdims=True)
    return pts.tolist(), idx, np.zeros((len(pts), 2)).tolist(), normals.tolist()


# The shaders are compiled with SHADOWS, SPECULAR and SMOOTH defined 0 or 1 (the renderer's
# setting, its light, flat or smooth triangles: each drawn by its own program): llvmpipe runs
# both sides of a branch, so a branch on a uniform or a per-vertex flag costs most of its work.
_LIGHT = """
float shade(vec3 nrm) {  // TinyRenderer's diffuse * max(0, n.l) + specular * max(r_z, 0)^2
    vec3 n = normalize(nrm);
    float d = max(0.0, dot(n, light_dir));
#if SPECULAR
    vec3 r = normalize(n * (dot(n, light_dir) * 2.0) - light_dir);
    return k_diffuse * d + k_specular * (max(r.z, 0.0) * max(r.z, 0.0));
#else
    return k_diffuse * d;
#endif
}
"""

_VERTEX = """
uniform mat4 mvp;
uniform mat4 light_mvp;
uniform vec3 light_dir;
uniform float k_diffuse;
uniform float k_specular;
in vec3 in_pos;
in vec3 in_nrm;
in vec2 in_uv;
in vec3 in_col;
in int in_layer;
in int in_body;
out vec3 v_nrm;
out vec2 v_uv;
out vec4 v_light;
flat out float v_shade;
flat out vec3 v_col;
flat out int v_layer;
flat out int v_body;
""" + _LIGHT + """
void main() {
    gl_Position = mvp * vec4(in_pos, 1.0);
#if SHADOWS
    v_light = light_mvp * vec4(in_pos, 1.0);
#endif
#if !SMOOTH
    // a flat face's three normals are its normal: its light is one number (TinyRenderer's
    // per-fragment normalize of that normal gives the same to a rounding)
    v_shade = shade(in_nrm);
#endif
    v_nrm = in_nrm;
    v_uv = in_uv;
    v_col = in_col;
    v_layer = in_layer;
    v_body = in_body;
}
"""

_FRAGMENT = """
uniform usampler2DArray textures;
uniform sampler2D shadow_map;
uniform vec3 light_dir;
uniform vec3 light_col;
uniform float k_ambient;
uniform float k_diffuse;
uniform float k_specular;
uniform int tex_px;
uniform ivec2 img_size;
in vec3 v_nrm;
in vec2 v_uv;
in vec4 v_light;
flat in float v_shade;
flat in vec3 v_col;
flat in int v_layer;
flat in int v_body;
layout(location = 0) out uint out_grey;  // 255 - grey: the cleared 0 is TinyRenderer's white
layout(location = 1) out int out_body;   // body + 1: the cleared 0 is "no body"
""" + _LIGHT + """
void main() {
    vec3 texel = vec3(255.0);
    if (v_layer >= 0) {
        ivec2 t = clamp(ivec2(fract(v_uv) * float(tex_px)), ivec2(0), ivec2(tex_px - 1));
        texel = vec3(texelFetch(textures, ivec3(t.x, tex_px - 1 - t.y, v_layer), 0).rgb);
    }
    vec3 c = floor(texel * v_col);
#if SMOOTH
    float direct = shade(v_nrm);  // TinyRenderer's: the interpolated normal, normalised
#else
    float direct = v_shade;
#endif
#if SHADOWS
    // TinyRenderer.cpp Shader::fragment: the light view's window position (its pixel x = k, row
    // y = H - 1 - image row, truncated and clamped), depth = 0.5 (z + w) in light clip space
    vec2 win = (v_light.xy / v_light.w * 0.5 + 0.5) * vec2(img_size);
    float xt = clamp(win.x - 0.5, 0.0, float(img_size.x - 1));
    float yt = clamp(float(img_size.y) - 0.5 - win.y, 0.0, float(img_size.y - 1));
    float nearest = texelFetch(shadow_map, ivec2(int(xt), img_size.y - 1 - int(yt)), 0).r;
    // 0.05: TinyRenderer's "magic coeff to avoid z-fighting"; 0.8: the direct light kept in shadow
    float shadow = (0.5 * (v_light.z + v_light.w) < nearest + 0.05) ? 1.0 : 0.8;
#else
    float shadow = 1.0;
#endif
    vec3 lit = k_ambient * c + shadow * direct * c * light_col;
    vec3 rgb = clamp(floor(lit), 0.0, 255.0);
    // rgb_to_grey: (299 R + 587 G + 114 B + 500) // 1000; the sum is an exact integer in a float and
    // the +0.5 keeps floor() off the rounding of * 0.001 (a vector integer division is slow in llvmpipe)
    uint grey = uint(floor((dot(rgb, vec3(299.0, 587.0, 114.0)) + 500.5) * 0.001));
    out_grey = 255u - grey;
    out_body = v_body + 1;
}
"""


def _source(body: str, shadows: bool, specular: bool, smooth: bool) -> str:
    defines = "".join(f"#define {k} {int(v)}\n" for k, v in (("SHADOWS", shadows), ("SPECULAR", specular), ("SMOOTH", smooth)))
    return f"#version 330\n{defines}{body}"


_SHADOW_VERTEX = """
#version 330
uniform mat4 light_mvp;
in vec3 in_pos;
out float v_z;
void main() {
    gl_Position = light_mvp * vec4(in_pos, 1.0);
    v_z = gl_Position.z;
}
"""

_SHADOW_FRAGMENT = """
#version 330
in float v_z;
out float out_z;  // the light camera's clip z, nearest kept (min blending)
void main() { out_z = v_z; }
"""

_VERTEX_DTYPE = np.dtype([("pos", "<f4", 3), ("nrm", "<f4", 3), ("uv", "<f4", 2), ("col", "<f4", 3),
                          ("layer", "<i4"), ("body", "<i4"), ("smooth", "<i4")])
_VERTEX_FORMAT = ("3f 3f 2f 3f 1i 1i 4x", "in_pos", "in_nrm", "in_uv", "in_col", "in_layer", "in_body")


def view_matrix_cv(cam_pos, R_world_from_cam) -> np.ndarray:
    """World -> camera (x right, y down, z forward), 4x4."""
    r = np.asarray(R_world_from_cam, dtype=float)
    m = np.eye(4)
    m[:3, :3] = r.T
    m[:3, 3] = -r.T @ np.asarray(cam_pos, dtype=float)
    return m


def projection(intrinsics: CameraIntrinsics, near: float = NEAR_M, far: float = FAR_M) -> np.ndarray:
    """Camera (x right, y down, z forward) -> clip, 4x4, with image row r at window y = r + 1/2.

    NDC x = 2 (u + 1/2) / W - 1 and NDC y = 2 (v + 1/2) / H - 1: OpenGL samples pixel (k, r) at
    window (k + 1/2, r + 1/2), so column k is drawn where ``project_points`` puts u = k (and the
    framebuffer's first row is the image's top row).
    """
    w, h = intrinsics.width, intrinsics.height
    m = np.zeros((4, 4))
    m[0, 0] = 2.0 * intrinsics.fx / w
    m[0, 2] = (2.0 * intrinsics.cx + 1.0) / w - 1.0
    m[1, 1] = 2.0 * intrinsics.fy / h
    m[1, 2] = (2.0 * intrinsics.cy + 1.0) / h - 1.0
    m[2, 2] = (far + near) / (far - near)
    m[2, 3] = -2.0 * far * near / (far - near)
    m[3, 2] = 1.0
    return m


def _light_view(lighting: Lighting) -> np.ndarray:
    """TinyRenderer's light camera, in our camera axes: at direction * distance, looking at the
    origin, z up (our_gl.cpp ``lookat``; TinyRenderer.cpp ``renderObject``)."""
    d = np.asarray(lighting.direction, dtype=float)
    eye = d / np.linalg.norm(d) * lighting.distance
    f = -eye / np.linalg.norm(eye)
    s = np.cross(f, [0.0, 0.0, 1.0])
    s /= np.linalg.norm(s)
    u = np.cross(s, f)
    # OpenGL camera (s, u, -f) -> ours (x right, y down, z forward) = (s, -u, f)
    return view_matrix_cv(eye, np.column_stack([s, -u, f]))


def _yaw_matrix(yaw: float) -> np.ndarray:
    c, s = math.cos(yaw), math.sin(yaw)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


class _Part:
    """One body: its mesh in its own frame (triangles, unindexed), its pose, where it sits in the buffer."""

    __slots__ = ("body", "verts", "first", "pos", "yaw")

    def __init__(self, body: int, verts: np.ndarray, pos, yaw: float) -> None:
        self.body, self.verts, self.pos, self.yaw = body, verts, np.asarray(pos, dtype=float), float(yaw)
        self.first = 0

    def world(self) -> np.ndarray:
        rot = _yaw_matrix(self.yaw)
        out = self.verts.copy()
        out["pos"] = self.verts["pos"] @ rot.T + self.pos
        out["nrm"] = self.verts["nrm"] @ rot.T
        return out


class _Scene:
    """The world's bodies walked in ``build_world``'s order (same ids, same meshes, same textures)."""

    def __init__(self, spec: WorldSpec) -> None:
        self.spec = spec
        self.parts: list[_Part] = []
        self.names: dict[int, str] = {}
        self.kinds: dict[int, str] = {}
        self.textures: dict[str, int] = {}  # texture cache name -> layer
        self.texture_images: list[np.ndarray] = []  # (px, px, 3) uint8 per layer
        # gate name -> [(part, (along the normal, to the left, up) from the opening's centre)], its centre z
        self.gate_parts: dict[str, list[tuple[_Part, tuple[float, float, float]]]] = {}
        self.gate_z: dict[str, float] = {}
        self._walk()

    def _layer(self, surface, key: str) -> int:
        name = texture_name(surface, key, self.spec.seed, TEXTURE_PX)
        if name not in self.textures:  # a gate's bars share one texture: generated (or read) once
            self.textures[name] = len(self.texture_images)
            self.texture_images.append(texture_pixels(surface, key, self.spec.seed))
        return self.textures[name]

    def _add(self, kind, name, mesh, colour, layer, pos, yaw) -> _Part:
        v, idx, uv, nr = mesh
        idx = np.asarray(idx, dtype=np.int64)
        verts = np.zeros(len(idx), dtype=_VERTEX_DTYPE)
        verts["pos"] = np.asarray(v, dtype=float)[idx]
        verts["nrm"] = np.asarray(nr, dtype=float)[idx]
        verts["uv"] = np.asarray(uv, dtype=float)[idx]
        verts["col"] = colour
        verts["layer"] = layer
        body = len(self.parts)  # PyBullet's ids: 0, 1, ... in creation order
        verts["body"] = body
        tri = verts["nrm"].reshape(-1, 3, 3)
        verts["smooth"] = np.repeat(~(tri == tri[:, :1]).all(axis=(1, 2)), 3).astype(np.int32)
        part = _Part(body, verts, pos, yaw)
        self.parts.append(part)
        self.kinds[body] = kind
        self.names[body] = name
        return part

    def box(self, kind, name, surface, key, centre, half, yaw=0.0, only_face=None) -> _Part:
        half = np.asarray(half, dtype=float)
        centre = np.asarray(centre, dtype=float)
        if surface.texture == "none" and only_face is None:  # a GEOM_BOX primitive: flat colour
            return self._add(kind, name, box_mesh_arrays(half, 1.0, np.zeros(3)), surface.color, -1, centre, yaw)
        cy, sy = math.cos(yaw), math.sin(yaw)
        local_origin = np.array([cy * centre[0] + sy * centre[1], -sy * centre[0] + cy * centre[1], centre[2]])
        textured = surface.texture != "none"
        tile = texture_tile_m(surface) if textured else 1.0
        mesh = box_mesh_arrays(half, tile, local_origin, only_face)
        colour = (1.0, 1.0, 1.0) if textured else surface.color
        return self._add(kind, name, mesh, colour, self._layer(surface, key) if textured else -1, centre, yaw)

    def cylinder(self, kind, name, surface, key, centre, radius, height, yaw) -> _Part:
        if surface.texture == "none":
            return self._add(kind, name, _primitive_cylinder_mesh(radius, height), surface.color, -1, centre, yaw)
        mesh = cylinder_mesh(radius, height, texture_tile_m(surface))
        return self._add(kind, name, mesh, (1.0, 1.0, 1.0), self._layer(surface, key), centre, yaw)

    def _walk(self) -> None:
        # the builder's own walk (gatenav.sitl.world.walk): the same bodies, ids and gate parts
        for info, parts in walk_world(self.spec, self):
            self.gate_z[info.name] = float(info.centre[2])
            self.gate_parts[info.name] = parts

    def place_gate(self, name: str, x: float, y: float, yaw: float, z: float | None = None) -> list[_Part]:
        """``BuiltWorld.place_gate``'s layout: the parts' poses for the gate at (x, y, yaw, z)."""
        c, s = math.cos(yaw), math.sin(yaw)
        zc = self.gate_z[name] if z is None else float(z)
        moved = []
        for part, (u, v, w) in self.gate_parts[name]:
            part.pos = np.array([x + c * u - s * v, y + s * u + c * v, zc + w])
            part.yaw = float(yaw)
            moved.append(part)
        return moved


class GLRenderer(Renderer):
    """The world drawn by OpenGL in a headless EGL context of its own (moderngl).

    ``client`` (a PyBullet client holding the same world, for the dataset generator's label rays)
    is not drawn: this renderer always builds its own scene from ``world_spec``, which that client
    was built from, so it draws the same thing.
    """

    name = "gl"

    def __init__(self, world_spec: WorldSpec | None = None, *, shadows: bool = False,
                 lighting: Lighting = DEFAULT_LIGHTING, client: int | None = None) -> None:
        if world_spec is None:
            raise ValueError("GLRenderer needs a world_spec to build")
        self.shadows = bool(shadows)
        self.lighting = lighting
        self._closed = True
        try:
            import moderngl
        except ImportError as err:
            raise RendererUnavailable(f"moderngl is not installed ({err}); pip install 'gatenav[gl]'") from None
        # llvmpipe's rasteriser threads would compete with the render workers' processes for the cores;
        # a frame this small is drawn fastest in the calling thread (benchmarks/bench_render.py)
        os.environ.setdefault("LP_NUM_THREADS", "0")
        try:
            ctx = moderngl.create_context(standalone=True, backend="egl", require=330)
        except Exception as err:  # glcontext raises plain Exceptions: no libEGL, no display, no device
            why = str(err).splitlines()[0] if str(err) else type(err).__name__
            raise RendererUnavailable(f"no headless EGL OpenGL 3.3 context ({why})") from None
        self.ctx = ctx
        self._mgl = moderngl
        self._closed = False
        try:
            with ctx:
                self._build(world_spec)
        except BaseException:
            self.close()
            raise

    @property
    def device(self) -> str:
        """What draws: the GL renderer string (e.g. "llvmpipe (LLVM 15.0.6, 256 bits)" or a GPU's name)."""
        with self.ctx:
            return self.ctx.info["GL_RENDERER"]

    def _build(self, spec: WorldSpec) -> None:
        ctx = self.ctx
        self.scene = _Scene(spec)
        self.body_names = dict(self.scene.names)
        self.body_kinds = dict(self.scene.kinds)
        # the buffer: every body's flat triangles (a gate's, all flat, in one run that set_gate_poses
        # rewrites), then the smooth ones (cylinder sides), each set drawn by its own program
        chunks, first = [], 0
        for part in self.scene.parts:
            part.first = first
            flat = part.verts["smooth"] == 0
            first += int(flat.sum())
            chunks.append(part.world()[flat])
        self._n_flat = first
        if any(part.verts["smooth"].any() for parts in self.scene.gate_parts.values() for part, _ in parts):
            raise ValueError("GLRenderer: a gate part with smooth triangles would not move in one run")
        chunks += [part.world()[part.verts["smooth"] != 0] for part in self.scene.parts]
        data = np.concatenate(chunks) if chunks else np.zeros(0, _VERTEX_DTYPE)
        self._n_verts = len(data)
        self._vbo = ctx.buffer(data.tobytes(), dynamic=bool(spec.moving_gates))
        specular = float(self.lighting.specular) != 0.0
        self._progs, self._vaos = [], []
        for smooth, count in ((False, self._n_flat), (True, self._n_verts - self._n_flat)):
            if count == 0 and smooth:
                continue
            prog = ctx.program(vertex_shader=_source(_VERTEX, self.shadows, specular, smooth),
                               fragment_shader=_source(_FRAGMENT, self.shadows, specular, smooth))
            self._progs.append(prog)
            self._vaos.append((ctx.vertex_array(prog, [(self._vbo, *_VERTEX_FORMAT)]),
                               0 if not smooth else self._n_flat, count))
        imgs = self.scene.texture_images or [np.zeros((TEXTURE_PX, TEXTURE_PX, 3), np.uint8)]
        px = imgs[0].shape[0]
        if any(im.shape != (px, px, 3) for im in imgs):
            raise ValueError(f"GLRenderer: textures must all be {px}x{px} RGB")
        self._textures = ctx.texture_array((px, px, len(imgs)), 3, np.stack(imgs).tobytes(), dtype="u1")
        self._textures.filter = (self._mgl.NEAREST, self._mgl.NEAREST)
        light = np.asarray(self.lighting.direction, dtype=float)
        light = light / np.linalg.norm(light)
        uniforms = {"light_dir": tuple(float(x) for x in light),
                    "light_col": tuple(float(x) for x in self.lighting.color),
                    "k_ambient": float(self.lighting.ambient), "k_diffuse": float(self.lighting.diffuse),
                    "k_specular": float(self.lighting.specular), "tex_px": px, "textures": 0, "shadow_map": 1}
        for prog in self._progs:
            for key, value in uniforms.items():
                if key in prog:  # the compiler drops what a variant does not use
                    prog[key].value = value
        self._light_view = _light_view(self.lighting)
        if self.shadows:
            self._shadow_prog = ctx.program(vertex_shader=_SHADOW_VERTEX, fragment_shader=_SHADOW_FRAGMENT)
            pos_only = f"3f {_VERTEX_DTYPE.itemsize - 12}x"
            self._shadow_vao = ctx.vertex_array(self._shadow_prog, [(self._vbo, pos_only, "in_pos")])
        self._targets: dict[tuple[int, int], tuple] = {}

    def _target(self, w: int, h: int):
        t = self._targets.get((w, h))
        if t is None:
            ctx = self.ctx
            grey = ctx.texture((w, h), 1, dtype="u1")
            body = ctx.texture((w, h), 1, dtype="i4")
            depth = ctx.depth_renderbuffer((w, h))
            # a frame without its mask draws into the grey target alone: the id output goes nowhere (4 % of a
            # frame on llvmpipe); the mask's framebuffer shares the grey texture and depth
            fbo = (ctx.framebuffer([grey], depth), ctx.framebuffer([grey, body], depth))
            shadow = None
            if self.shadows:
                smap = ctx.texture((w, h), 1, dtype="f4")
                smap.filter = (self._mgl.NEAREST, self._mgl.NEAREST)
                sdepth = ctx.depth_renderbuffer((w, h))
                shadow = (smap, ctx.framebuffer([smap], sdepth))
            t = (fbo, grey, body, depth, shadow)
            self._targets[(w, h)] = t
        return t

    def render(self, intrinsics: CameraIntrinsics, cam_pos, R_world_from_cam, *, segmentation: bool = False):
        if self._closed:
            raise RuntimeError("renderer is closed")
        # GL calls go to the thread's current context: another GLRenderer (or any GL user) in this
        # process may have made its own current since (~2 us to switch)
        with self.ctx:
            return self._render(intrinsics, cam_pos, R_world_from_cam, segmentation)

    def _render(self, intrinsics: CameraIntrinsics, cam_pos, R_world_from_cam, segmentation: bool):
        moderngl = self._mgl
        ctx = self.ctx
        w, h = intrinsics.width, intrinsics.height
        fbo, _, _, _, shadow = self._target(w, h)
        proj = projection(intrinsics)
        mvp = proj @ view_matrix_cv(cam_pos, R_world_from_cam)
        ctx.enable(moderngl.DEPTH_TEST | moderngl.CULL_FACE)
        # the y flip of ``projection`` mirrors the window: counter-clockwise faces are drawn clockwise
        ctx.front_face = "cw"
        ctx.depth_func = "<="
        if shadow is not None:
            # TinyRenderer's light camera uses the view's projection and image size (TinyRenderer.cpp)
            light_mvp = proj @ self._light_view
            smap, sfbo = shadow
            sfbo.use()
            ctx.disable(moderngl.CULL_FACE)  # renderObjectDepth draws both sides
            sfbo.clear(red=1e30, depth=1.0)
            self._shadow_prog["light_mvp"].write(light_mvp.T.astype("f4").tobytes())
            self._shadow_vao.render(moderngl.TRIANGLES, vertices=self._n_verts)
            ctx.enable(moderngl.CULL_FACE)
            smap.use(location=1)
            for prog in self._progs:
                prog["light_mvp"].write(light_mvp.T.astype("f4").tobytes())
                prog["img_size"].value = (w, h)
        fbo = fbo[1] if segmentation else fbo[0]
        fbo.use()
        fbo.clear(0.0, 0.0, 0.0, 0.0, depth=1.0)
        mvp32 = mvp.T.astype("f4").tobytes()
        self._textures.use(location=0)
        for prog, (vao, first, count) in zip(self._progs, self._vaos):
            prog["mvp"].write(mvp32)
            vao.render(moderngl.TRIANGLES, vertices=count, first=first)
        raw = np.frombuffer(fbo.read(components=1, attachment=0, dtype="u1", alignment=1), dtype=np.uint8)
        grey = (255 - raw).astype(np.uint8).reshape(h, w)
        if not segmentation:
            return grey
        ids = np.frombuffer(fbo.read(components=1, attachment=1, dtype="i4"), dtype=np.int32).reshape(h, w)
        return grey, (ids - 1).astype(np.int32)

    def set_gate_poses(self, poses) -> None:
        if self._closed:
            raise RuntimeError("renderer is closed")
        for name, pose in poses.items():
            if name not in self.scene.gate_parts:
                raise KeyError(f"GLRenderer: no gate {name!r} in world {self.scene.spec.name!r}")
            moved = self.scene.place_gate(name, *pose)
            data = np.concatenate([part.world() for part in moved])  # boxes: all in the flat run
            with self.ctx:
                self._vbo.write(data.tobytes(), offset=moved[0].first * _VERTEX_DTYPE.itemsize)

    def close(self) -> None:
        if self._closed:
            return
        self._closed = True
        try:
            self.ctx.release()
        except Exception:
            pass
