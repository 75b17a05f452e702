"""Frames from the physics world: MuJoCo's own rasteriser (``mujoco.Renderer``, offscreen) renders
what the robot's camera sees in the trial's world as it is at that instant, the robot's own
base, arm and gripper included where they are, and the door in its true state.

One :class:`WorldCamera` per world renders colour, metric z-depth and a per-pixel part label
(from MuJoCo's segmentation pass) from any camera pose X_WC with the colour intrinsics K
(symmetric, square pixels: MuJoCo's vertical field of view). The sensor model is not applied
here: pipeline.sim.render.apply_sensor_model takes these noise-free images as it takes the ray
caster's (pipeline.execution.perceive.render_capture_mujoco puts the two together).

:func:`add_render_assets` gives the world what a camera needs and the physics does not: builtin
textures and materials on leaf, frame, walls and floor (a visual-only floor plane), a light,
colours for the robot, and the camera. :meth:`WorldCamera.set_appearance` colours them per
scene (the albedos and light levels the ray-cast scene of the same door drew). A dressed scene's
shapes (pipeline.physics.dressing) keep their own materials and are labelled Part.CLUTTER; clear
glazing is drawn in the colour pass and left out of the id pass, so depth and labels through a
vision panel are those of what lies behind it (a D435i's stereo pair matches through clear glass).

Headless rendering takes EGL (``MUJOCO_GL=egl``, settled in pipeline.physics before MuJoCo is
imported); with no GPU, Mesa's llvmpipe rasterises on the CPU. A renderer that cannot start raises
:class:`RendererUnavailable` naming the variable and the Debian packages.
"""

from __future__ import annotations

import os
from dataclasses import dataclass

import mujoco
import numpy as np

import pipeline.physics as physics_package
from pipeline.physics.dressing import GLASS_PREFIX, LEAF_FACE_PREFIX
from pipeline.sim.config import Part

__all__ = ["RendererUnavailable", "WorldCamera", "WorldView", "add_render_assets", "check_renderer",
           "EGL_PACKAGES", "RENDERERS", "CAMERA_NAME"]

RENDERERS = ("mujoco", "raycast")
CAMERA_NAME = "frame_camera"
# what EGL rendering on Mesa needs at run time (scripts/system_deps.sh installs them)
EGL_PACKAGES = ("libegl1", "libopengl0", "libegl-mesa0", "libgl1-mesa-dri")
_NEAR_M, _FAR_M = 0.02, 30.0  # clipping planes: nearer than the camera's own housing front, past any wall
# optical frame C (x right, y down, z forward) to MuJoCo's camera frame (x right, y up, looking along -z)
_R_C_MJ = np.diag([1.0, -1.0, -1.0])
_MATERIALS = ("leaf", "frame", "wall", "floor", "metal")


class RendererUnavailable(ValueError):
    """MuJoCo's renderer cannot start here: the message says which variable and packages to set."""


def _unavailable(reason: str) -> RendererUnavailable:
    now = physics_package.INVALID_MUJOCO_GL or os.environ.get(physics_package.GL_VARIABLE)
    platform = os.environ.get("PYOPENGL_PLATFORM", "")
    if platform.lower() not in ("", "egl"):  # EGL's loader refuses another PyOpenGL platform
        reason += f" (PYOPENGL_PLATFORM={platform!r}: unset it or set it to egl)"
    return RendererUnavailable(
        f"the MuJoCo renderer cannot start: {reason.rstrip('. ')}. Headless rendering needs {physics_package.GL_VARIABLE}=egl "
        f"(set it before Python starts; now {'unset' if now is None else f'{physics_package.GL_VARIABLE}={now!r}'}) "
        f"and the Debian "
        f"packages {' '.join(EGL_PACKAGES)} (apt-get install; `make deps` does it); or ask for the ray caster "
        f"with --renderer raycast")


@dataclass(frozen=True)
class WorldView:
    """One noise-free view. color (H, W, 3) uint8; depth_m (H, W) float32 z-depth [m] (0 = no
    surface); part (H, W) uint8 labels (pipeline.sim.config.Part; the robot is Part.CLUTTER);
    geom (H, W) int32 the MuJoCo geom id of each pixel (-1 = none)."""

    color: np.ndarray
    depth_m: np.ndarray
    part: np.ndarray
    geom: np.ndarray


def _texture(spec: mujoco.MjSpec, name: str, builtin, rgb1, rgb2, mark=mujoco.mjtMark.mjMARK_NONE,
             random: float = 0.0, markrgb=(0.0, 0.0, 0.0), size: int = 256) -> None:
    spec.add_texture(name=name, type=mujoco.mjtTexture.mjTEXTURE_2D, builtin=builtin, rgb1=list(rgb1),
                     rgb2=list(rgb2), mark=mark, random=random, markrgb=list(markrgb), width=size, height=size)


def _material(spec: mujoco.MjSpec, name: str, texture: str | None, repeat: tuple[float, float],
              specular: float = 0.2, shininess: float = 0.3) -> None:
    m = spec.add_material(name=name, specular=specular, shininess=shininess, texrepeat=list(repeat), texuniform=True)
    if texture is not None:
        m.textures[int(mujoco.mjtTextureRole.mjTEXROLE_RGB)] = texture


def add_render_assets(spec: mujoco.MjSpec, floor_centre_xy: np.ndarray) -> None:
    """Textures, materials, a visual floor around ``floor_centre_xy`` (2,) [m], a light and the
    camera, added to a world's spec after its door and walls (materials by geom name: the door's
    ``leaf_panel``, ``jamb_*``/``frame_*``, ``wall_*``, ``handle_*``). Nothing here collides or
    has mass: the dynamics are those of the world without it."""
    # robot_spec discards the URDF's visual geoms (every geom left collides); discardvisual would
    # also drop these contype-0 geoms and every material and texture at compile time
    spec.compiler.discardvisual = False
    B, M = mujoco.mjtBuiltin, mujoco.mjtMark
    # textures are grey patterns; each material's rgba (set per scene) gives the colour
    _texture(spec, "tex_leaf", B.mjBUILTIN_GRADIENT, (1.0, 1.0, 1.0), (0.82, 0.82, 0.82), M.mjMARK_RANDOM, 0.08,
             (0.7, 0.7, 0.7))
    _texture(spec, "tex_frame", B.mjBUILTIN_FLAT, (1.0, 1.0, 1.0), (1.0, 1.0, 1.0), M.mjMARK_EDGE, 0.0,
             (0.8, 0.8, 0.8), size=64)
    _texture(spec, "tex_wall", B.mjBUILTIN_FLAT, (1.0, 1.0, 1.0), (1.0, 1.0, 1.0), M.mjMARK_RANDOM, 0.25,
             (0.9, 0.9, 0.88))
    _texture(spec, "tex_floor", B.mjBUILTIN_CHECKER, (1.0, 1.0, 1.0), (0.8, 0.8, 0.8), M.mjMARK_EDGE, 0.0,
             (0.55, 0.55, 0.55))
    _material(spec, "leaf", "tex_leaf", (1.5, 1.5))
    _material(spec, "frame", "tex_frame", (4.0, 4.0))
    _material(spec, "wall", "tex_wall", (2.0, 2.0), specular=0.05)
    _material(spec, "floor", "tex_floor", (2.0, 2.0))
    _material(spec, "metal", None, (1.0, 1.0), specular=0.8, shininess=0.8)
    for g in spec.geoms:
        name = g.name or ""
        if name == "leaf_panel":
            g.material = "leaf"
        elif name.startswith(("jamb_", "frame_")):
            g.material = "frame"
        elif name.startswith("wall_"):
            g.material = "wall"
        elif name.startswith("handle_"):
            g.material = "metal"
        else:  # the robot: a white arm, a dark base, gripper and camera (an xArm 7 on a mobile base)
            g.rgba = [0.88, 0.88, 0.86, 1.0]
    for body_name in ("base_link", "gripper_base", "finger_left", "finger_right", "camera_link"):
        body = spec.body(body_name)
        if body is not None:
            for g in body.geoms:
                g.rgba = [0.16, 0.16, 0.17, 1.0]
    cx, cy = np.asarray(floor_centre_xy, dtype=float)[:2]
    floor = spec.worldbody.add_geom(name="floor", type=mujoco.mjtGeom.mjGEOM_PLANE, size=[8.0, 8.0, 0.1],
                                    pos=[cx, cy, 0.0], material="floor")
    floor.contype, floor.conaffinity, floor.group = 0, 0, 1
    spec.worldbody.add_light(name="ceiling", pos=[cx, cy, 2.6], dir=[0.0, 0.0, -1.0], castshadow=False,
                             diffuse=[0.25, 0.25, 0.25], ambient=[0.0, 0.0, 0.0], specular=[0.2, 0.2, 0.2],
                             type=mujoco.mjtLightType.mjLIGHT_DIRECTIONAL)
    spec.worldbody.add_camera(name=CAMERA_NAME)


def _gl_context_class():
    """EGL's context unless MUJOCO_GL names another backend. MuJoCo binds ``mujoco.GLContext`` when
    it is first imported, from MUJOCO_GL as it was then (unset: GLFW, which needs a display): a
    process that imported MuJoCo before pipeline.physics could set the variable gets EGL here all
    the same."""
    requested = os.environ.get(physics_package.GL_VARIABLE, "").lower().strip()
    if requested in ("", "egl"):
        from mujoco.egl import GLContext

        return GLContext
    return mujoco.GLContext


def check_renderer() -> None:
    """Start MuJoCo's offscreen renderer once on a tiny model; raise :class:`RendererUnavailable`
    with the reason when it cannot (a command calls this before its first trial)."""
    model = mujoco.MjModel.from_xml_string(
        "<mujoco><worldbody><geom type='box' size='.1 .1 .1'/><camera name='c' pos='0 0 1'/></worldbody></mujoco>")
    WorldCamera(model, 16, 16, labels=False).close()


class WorldCamera:
    """MuJoCo's offscreen renderer on a world's model (one per world; not thread-safe)."""

    def __init__(self, model: mujoco.MjModel, width: int, height: int, labels: bool = True):
        if physics_package.INVALID_MUJOCO_GL is not None:
            raise _unavailable(f"{physics_package.GL_VARIABLE}={physics_package.INVALID_MUJOCO_GL!r} is not a "
                               f"backend MuJoCo knows (egl, osmesa, glx, glfw)")
        if os.environ.get(physics_package.GL_VARIABLE, "").lower().strip() in physics_package.VALID_MUJOCO_GL[:5]:
            raise _unavailable(f"rendering is disabled by {physics_package.GL_VARIABLE}="
                               f"{os.environ[physics_package.GL_VARIABLE]!r}")
        self.model, self.width, self.height = model, int(width), int(height)
        model.vis.global_.offwidth = max(int(model.vis.global_.offwidth), self.width)
        model.vis.global_.offheight = max(int(model.vis.global_.offheight), self.height)
        extent = float(model.stat.extent)
        model.vis.map.znear, model.vis.map.zfar = _NEAR_M / extent, _FAR_M / extent
        # no multisampling: one sample per pixel, as the ray caster (and the id pass, which MuJoCo
        # never multisamples); on llvmpipe it halves the colour pass
        model.vis.quality.offsamples = 0
        try:
            self._gl = _gl_context_class()(self.width, self.height)
            self._gl.make_current()
            self._context = mujoco.MjrContext(model, mujoco.mjtFontScale.mjFONTSCALE_150)
        except Exception as exc:  # noqa: BLE001 - any backend failure (ImportError, EGL errors) is one reason
            raise _unavailable(f"{type(exc).__name__}: {exc}".strip()) from exc
        mujoco.mjr_setBuffer(mujoco.mjtFramebuffer.mjFB_OFFSCREEN, self._context)
        self._context.readDepthMap = mujoco.mjtDepthMap.mjDEPTH_ZEROFAR
        self._scene = mujoco.MjvScene(model, maxgeom=10000)
        self._option, self._perturb = mujoco.MjvOption(), mujoco.MjvPerturb()
        self._rect = mujoco.MjrRect(0, 0, self.width, self.height)
        self._camera = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_CAMERA, CAMERA_NAME)
        if self._camera < 0:
            self._camera = 0
        self._view_camera = mujoco.MjvCamera()
        self._view_camera.type = mujoco.mjtCamera.mjCAMERA_FIXED
        self._view_camera.fixedcamid = self._camera
        self._rgb = np.empty((self.height, self.width, 3), np.uint8)
        self._ids = np.empty((self.height, self.width, 3), np.uint8)
        self._zbuf = np.empty((self.height, self.width), np.float32)
        self._part_of_geom = self._geom_parts() if labels else None
        self._materials = {name: mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_MATERIAL, name) for name in _MATERIALS}
        # clear glazing (a vision panel): drawn in colour, left out of the depth and label pass
        self._glass = {g for g in range(model.ngeom)
                       if mujoco.mj_id2name(model, mujoco.mjtObj.mjOBJ_GEOM, g) == GLASS_PREFIX}

    def _geom_parts(self) -> np.ndarray:
        """Part label (ngeom + 1,) per geom id + 1 (index 0: no geom)."""
        m = self.model
        lut = np.full(m.ngeom + 1, Part.CLUTTER, dtype=np.uint8)
        lut[0] = Part.NONE
        for g in range(m.ngeom):
            name = mujoco.mj_id2name(m, mujoco.mjtObj.mjOBJ_GEOM, g) or ""
            if name == "leaf_panel" or name.startswith(LEAF_FACE_PREFIX):
                lut[g + 1] = Part.LEAF
            elif name.startswith(("jamb_", "frame_")):
                lut[g + 1] = Part.FRAME
            elif name.startswith("wall_"):
                lut[g + 1] = Part.WALL
            elif name == "floor":
                lut[g + 1] = Part.FLOOR
            elif name.startswith("handle_"):
                lut[g + 1] = Part.HANDLE_OTHER  # until set_appearance names the seen face
        return lut

    def set_appearance(self, materials, seen_face: str | None = None) -> None:
        """Colour leaf, frame, wall, floor and handles with a scene's albedos
        (pipeline.sim.scene.Materials) and set the head light to its ambient and diffuse levels;
        the handle on ``seen_face`` is labelled Part.HANDLE, the other Part.HANDLE_OTHER."""
        m = self.model
        for name, part in (("leaf", Part.LEAF), ("frame", Part.FRAME), ("wall", Part.WALL), ("floor", Part.FLOOR),
                           ("metal", Part.HANDLE)):
            if self._materials[name] >= 0:
                m.mat_rgba[self._materials[name], :3] = np.asarray(materials.albedo[part], dtype=float)
        m.vis.headlight.ambient[:] = float(materials.ambient)
        m.vis.headlight.diffuse[:] = 0.85 * float(materials.diffuse)  # with the ceiling light's 0.25
        if self._part_of_geom is not None and seen_face is not None:
            prefix = f"handle_{'pos' if seen_face == '+y' else 'neg'}_"
            for g in range(m.ngeom):
                name = mujoco.mj_id2name(m, mujoco.mjtObj.mjOBJ_GEOM, g) or ""
                if name.startswith("handle_"):
                    self._part_of_geom[g + 1] = Part.HANDLE if name.startswith(prefix) else Part.HANDLE_OTHER

    def render(self, data: mujoco.MjData, X_WC: np.ndarray, K: np.ndarray) -> WorldView:
        """Colour, z-depth and labels from camera pose X_WC (4, 4) (optical frame) with colour
        intrinsics K (3, 3) at this camera's size, of the world as ``data`` holds it now."""
        K = np.asarray(K, dtype=float)
        W, H = self.width, self.height
        if (abs(K[0, 0] - K[1, 1]) > 1e-6 * K[0, 0] or abs(K[0, 2] - (W - 1) / 2.0) > 1e-6
                or abs(K[1, 2] - (H - 1) / 2.0) > 1e-6):
            raise ValueError(f"K: the MuJoCo renderer takes square pixels and a centred principal point "
                             f"((W-1)/2, (H-1)/2) = ({(W - 1) / 2}, {(H - 1) / 2}) at {W}x{H}, got {K.tolist()}")
        X_WC = np.asarray(X_WC, dtype=float)
        # the camera is placed in data only (cam_xpos/xmat are outputs of the kinematics: the next
        # step recomputes them), so rendering leaves the simulation untouched
        data.cam_xpos[self._camera] = X_WC[:3, 3]
        data.cam_xmat[self._camera] = (X_WC[:3, :3] @ _R_C_MJ).reshape(-1)
        self.model.cam_fovy[self._camera] = float(np.rad2deg(2.0 * np.arctan(H / (2.0 * K[1, 1]))))
        m, scene, ctx = self.model, self._scene, self._context
        self._gl.make_current()
        mujoco.mjv_updateScene(m, data, self._option, self._perturb, self._view_camera, mujoco.mjtCatBit.mjCAT_ALL,
                               scene)
        mujoco.mjr_render(self._rect, scene, ctx)
        mujoco.mjr_readPixels(self._rgb, None, self._rect, ctx)
        # second pass: each geom in its id colour (no lighting, textures or blending: exact ids), and the
        # depth buffer read with it (MuJoCo's own Renderer reads depth in this mode for its accuracy)
        flags = scene.flags.copy()
        scene.flags[mujoco.mjtRndFlag.mjRND_SEGMENT] = True
        scene.flags[mujoco.mjtRndFlag.mjRND_IDCOLOR] = True
        if self._glass:  # a D435i's stereo pair sees through clear glass: the depth is what lies behind it
            for g in scene.geoms[:scene.ngeom]:
                if g.objtype == int(mujoco.mjtObj.mjOBJ_GEOM) and g.objid in self._glass:
                    g.size[:] = 0.0  # a degenerate box draws no pixel (the scene is rebuilt on the next render)
        try:
            mujoco.mjr_render(self._rect, scene, ctx)
            mujoco.mjr_readPixels(self._ids, self._zbuf, self._rect, ctx)
        finally:
            scene.flags[:] = flags
        # GL's rows run bottom-up
        color = np.ascontiguousarray(self._rgb[::-1])
        segid = self._ids[::-1].astype(np.int32)
        segid = segid[..., 0] + (segid[..., 1] << 8) + (segid[..., 2] << 16)  # 0: background, else segid + 1
        geom_of_segid = np.full(scene.ngeom + 1, -1, dtype=np.int32)
        for g in scene.geoms[:scene.ngeom]:
            if g.segid >= 0 and g.objtype == int(mujoco.mjtObj.mjOBJ_GEOM):
                geom_of_segid[g.segid + 1] = g.objid
        geom = geom_of_segid[np.minimum(segid, scene.ngeom)]
        # reversed-Z perspective depth to metric z (as mujoco.Renderer does, in float64)
        extent = float(m.stat.extent)
        near, far = np.float32(m.vis.map.znear * extent), np.float32(m.vis.map.zfar * extent)
        c = np.float32(-0.5) * (-(far + near) / (far - near)) - np.float32(0.5)
        d = np.float32(-0.5) * (-(np.float32(2) * far * near) / (far - near))
        depth = (float(d) / (self._zbuf[::-1].astype(np.float64) + float(c))).astype(np.float32)
        depth[(geom < 0) | (depth >= 0.999 * far)] = 0.0
        if self._part_of_geom is not None:
            part = self._part_of_geom[geom + 1]
        else:
            part = np.where(geom >= 0, np.uint8(Part.CLUTTER), np.uint8(Part.NONE))
        return WorldView(color=color, depth_m=depth, part=part.astype(np.uint8), geom=geom)

    def close(self) -> None:
        """Free the GL context (also on garbage collection)."""
        gl = getattr(self, "_gl", None)
        if gl is None:
            return
        try:
            gl.make_current()
            if getattr(self, "_context", None) is not None:
                self._context.free()
        finally:
            gl.free()
            self._gl, self._context = None, None

    def __del__(self) -> None:
        try:
            self.close()
        except Exception:  # noqa: BLE001 - interpreter shutdown: nothing left to free into
            pass
