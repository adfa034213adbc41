"""Scene geometry: camera orientations, the map's mesh, small cv2 plots and the nodes each view draws
(a client's ``client.scene``); the tabs decide what to draw and when."""
from __future__ import annotations

import json
import math
import struct

import cv2
import numpy as np

from nwm.worlds import ROBOT_RADIUS
from server.responses import Candidate

EYE = 0.5      # metres: the camera height the frames were rendered at
WALL_H = 2.0
FOV = math.radians(90)
ZONE_RED = (230, 30, 30)
# The frames on the scene's frustums: JPEG, which viser encodes in 1.1 ms a 64x64 frame against 5.4 for PNG (this
# AMD EPYC); a rollout draws 16 and a held drive key one per step. The page's strips stay lossless PNG.
FRUSTUM_IMAGE = {"format": "jpeg", "jpeg_quality": 90}


def yaw_wxyz(yaw: float) -> tuple:
    """Quaternion of a camera looking along ``yaw`` on the ground (OpenCV: +z forward, +y down)."""
    import viser.transforms as tf
    f = np.array([math.cos(yaw), math.sin(yaw), 0.0])
    right = np.array([math.sin(yaw), -math.cos(yaw), 0.0])
    down = np.array([0.0, 0.0, -1.0])
    return tuple(tf.SO3.from_matrix(np.stack([right, down, f], 1)).wxyz)


def z_wxyz(yaw: float) -> tuple:
    return (math.cos(yaw / 2), 0.0, 0.0, math.sin(yaw / 2))


def tiles_x3(tiles) -> np.ndarray:
    """Frames side by side, enlarged 3x without smoothing (the GUI's image panels)."""
    return cv2.resize(np.concatenate(tiles, 1), None, fx=3, fy=3, interpolation=cv2.INTER_NEAREST)


def ground_points(xy, z: float) -> np.ndarray:
    xy = np.asarray(xy)[:, :2]
    return np.concatenate([xy, np.full((len(xy), 1), z)], 1).astype(np.float32)


def map_mesh(world_map, wall_height: float = WALL_H) -> bytes:
    """One vertex-coloured mesh of the wall faces, the solid tops and the pillars, as matte GLB."""
    import trimesh
    verts, faces, colours = [], [], []

    def quad(p0, p1, rgb, z0=0.0, z1=wall_height):
        base = sum(len(v) for v in verts)
        verts.append(np.array([[p0[0], p0[1], z0], [p1[0], p1[1], z0], [p1[0], p1[1], z1], [p0[0], p0[1], z1]]))
        faces.append(np.array([[0, 1, 2], [0, 2, 3]]) + base)   # one winding: the material is double-sided
        colours.append(np.tile(np.append(rgb, 255), (4, 1)))
    for seg, rgb in zip(world_map.segments, world_map.segment_rgb()):
        quad(seg[:2], seg[2:], rgb)
    for x0, y0, x1, y1 in world_map.solids:
        base = sum(len(v) for v in verts)
        verts.append(np.array([[x0, y0, wall_height], [x1, y0, wall_height], [x1, y1, wall_height], [x0, y1, wall_height]]))
        faces.append(np.array([[0, 1, 2], [0, 2, 3]]) + base)
        colours.append(np.tile([70, 70, 70, 255], (4, 1)))
    for (x, y, r), (lo, hi) in zip(world_map.cylinders, world_map.cylinder_rgb()):
        n = 20
        ang = np.linspace(0, 2 * np.pi, n, endpoint=False)
        ring = np.stack([x + r * np.cos(ang), y + r * np.sin(ang)], 1)
        for half, rgb in ((0, lo), (1, hi)):
            z0, z1 = half * wall_height / 2, (half + 1) * wall_height / 2
            for i in range(n):
                quad(ring[i], ring[(i + 1) % n], rgb, z0, z1)
    mesh = trimesh.Trimesh(np.concatenate(verts), np.concatenate(faces), vertex_colors=np.concatenate(colours),
                           process=False)
    return matte_glb(mesh)


def matte_glb(mesh) -> bytes:
    """The mesh as GLB with one matte, double-sided material (no metal, fully rough). Exported bare, a vertex-coloured mesh gets
    glTF's default material, metallic 1, which only an environment map lights; the scene has none (see
    ``server.scene.host``: in software WebGL image-based lighting costs most of each render)."""
    glb = mesh.export(file_type="glb")
    json_len = struct.unpack_from("<I", glb, 12)[0]
    doc = json.loads(glb[20:20 + json_len])
    doc["materials"] = [{"pbrMetallicRoughness": {"metallicFactor": 0.0, "roughnessFactor": 1.0},
                         "doubleSided": True}]
    for m in doc["meshes"]:
        for primitive in m["primitives"]:
            primitive["material"] = 0
    text = json.dumps(doc, separators=(",", ":")).encode()
    text += b" " * (-len(text) % 4)                       # chunks are 4-byte aligned, JSON padded with spaces
    rest = glb[20 + json_len:]                            # the binary chunk, as exported
    return struct.pack("<III", 0x46546C67, 2, 12 + 8 + len(text) + len(rest)) + \
        struct.pack("<II", len(text), 0x4E4F534A) + text + rest


def plot_curve(values: dict, width: int = 300, height: int = 120, title: str = "") -> np.ndarray:
    """A small line plot (uint8 RGB) of named series {name: (values, colour, lo, hi)} drawn with cv2."""
    img = np.full((height, width, 3), 255, np.uint8)
    pad = 22
    cv2.rectangle(img, (pad, 6), (width - 6, height - pad), (200, 200, 200), 1)
    for vals, colour, lo, hi in values.values():
        vals = [v for v in vals if v is not None and np.isfinite(v)]
        if not vals:
            continue
        xs = np.linspace(pad, width - 6, max(len(vals), 2))[:len(vals)]
        ys = (height - pad) - (np.clip(vals, lo, hi) - lo) / max(hi - lo, 1e-9) * (height - pad - 6)
        pts = np.stack([xs, ys], 1).round().astype(np.int32)
        cv2.polylines(img, [pts.reshape(-1, 1, 2)], False, colour, 2, cv2.LINE_AA)
        for p in pts:
            cv2.circle(img, tuple(p), 2, colour, -1)
    cv2.putText(img, title, (pad, height - 6), cv2.FONT_HERSHEY_SIMPLEX, 0.35, (40, 40, 40), 1, cv2.LINE_AA)
    return img


def look_down_at(client, cx: float, cy: float, size: float) -> None:
    """Point the client's camera at an area of ``size`` metres from above and a little south."""
    try:
        client.camera.position = (cx, cy - 0.35 * size, 1.1 * size)
        client.camera.look_at = (cx, cy, 0.0)
    except Exception:  # noqa: BLE001 - camera may not be ready on a fresh client
        pass


def draw_map(sc, world_map, mesh: bytes) -> None:
    xmin, ymin, xmax, ymax = world_map.bounds
    cx, cy = (xmin + xmax) / 2, (ymin + ymax) / 2
    sc.add_box("/map/floor", color=tuple(int(c) for c in world_map.floor_rgb),
               dimensions=(xmax - xmin, ymax - ymin, 0.02), position=(cx, cy, -0.011))
    sc.add_glb("/map/walls", glb_data=mesh)
    sc.add_grid("/map/grid", width=xmax - xmin, height=ymax - ymin, cell_size=1.0, section_size=5.0,
                position=(cx, cy, 0.001))


def draw_grid_around(sc, poses: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """A grid (no walls) 2 m around recorded poses; returns its centre and size."""
    sc.remove_by_name("/map")
    lo, hi = poses[:, :2].min(0) - 2.0, poses[:, :2].max(0) + 2.0
    c, size = (lo + hi) / 2, hi - lo
    sc.add_grid("/map/grid", width=float(size[0]), height=float(size[1]), cell_size=1.0, section_size=5.0,
                position=(float(c[0]), float(c[1]), 0.0))
    return c, size


def draw_recorded(sc, poses: np.ndarray, t: int, frame: np.ndarray) -> None:
    """A dataset's recorded trajectory (grey) and its frame ``t`` on a raised frustum."""
    sc.add_point_cloud("/dataset/recorded", ground_points(poses, 0.03), colors=(120, 120, 140), point_size=0.05)
    p = poses[t]
    sc.add_camera_frustum("/dataset/frame", fov=FOV, aspect=1.0, scale=0.35, color=(120, 60, 160), image=frame,
                          **FRUSTUM_IMAGE, position=(p[0], p[1], EYE + 0.4), wxyz=yaw_wxyz(float(p[2])))


def draw_start(sc, s) -> None:
    sc.add_frame("/start", axes_length=0.5, axes_radius=0.03, position=(s[0], s[1], 0.05), wxyz=z_wxyz(s[2]))
    sc.add_label("/start/label", "start", position=(0, 0, 0.6))
    sc.add_camera_frustum("/start_cam", fov=FOV, aspect=1.0, scale=0.25, color=(20, 20, 20),
                          position=(s[0], s[1], EYE), wxyz=yaw_wxyz(s[2]))


def draw_goal(sc, g) -> None:
    if g is None:
        sc.remove_by_name("/goal")
        return
    sc.add_camera_frustum("/goal", fov=FOV, aspect=1.0, scale=0.35, color=(200, 30, 200),
                          position=(g[0], g[1], EYE), wxyz=yaw_wxyz(float(g[2])))
    sc.add_label("/goal/label", "goal", position=(0, -0.3, 0))


def draw_forbidden(sc, rects, circles) -> None:
    sc.remove_by_name("/zones")
    for i, (x0, y0, x1, y1) in enumerate(rects):
        sc.add_box(f"/zones/{i}", color=ZONE_RED, dimensions=(x1 - x0, y1 - y0, 0.05), opacity=0.45,
                   position=((x0 + x1) / 2, (y0 + y1) / 2, 0.03))
    for i, (cx, cy, r) in enumerate(circles):
        sc.add_cylinder(f"/zones/c{i}", radius=float(r), height=0.05, color=ZONE_RED, opacity=0.45,
                        position=(float(cx), float(cy), 0.03))


def draw_path(sc, pts: list, poses: np.ndarray, violations: list, walls: list) -> None:
    """The drawn path through ``pts`` (start and waypoints), its frame poses, the ones in a zone (red) and the
    ones where the robot bumps a wall (orange)."""
    if len(pts) >= 2:
        sc.add_spline_catmull_rom("/path/line", ground_points(pts, 0.04), tension=0.0, curve_type="catmullrom",
                                  thickness=0.04, color=(240, 200, 40))
    else:
        sc.remove_by_name("/path/line")
    if len(poses):
        sc.add_point_cloud("/path/steps", ground_points(poses, 0.06), colors=(30, 30, 30), point_size=0.07)
    else:
        sc.remove_by_name("/path/steps")
    if violations and len(poses):
        sc.add_point_cloud("/path/violations", ground_points(poses[violations], 0.09), colors=(255, 0, 0),
                           point_size=0.14)
    else:
        sc.remove_by_name("/path/violations")
    if walls and len(poses):
        sc.add_point_cloud("/path/walls", ground_points(poses[walls], 0.1), colors=(255, 140, 0), point_size=0.16)
    else:
        sc.remove_by_name("/path/walls")


def draw_waypoint(sc, i: int, xy):
    """Waypoint ``i``: a draggable ball with its number; returns the drag handle."""
    ctrl = sc.add_transform_controls(f"/waypoints/{i}", scale=0.45, active_axes=(True, True, False),
                                     disable_rotations=True, disable_sliders=False,
                                     position=(xy[0], xy[1], 0.05), depth_test=False)
    sc.add_icosphere(f"/waypoints/{i}/ball", radius=0.09, color=(240, 200, 40))
    sc.add_label(f"/waypoints/{i}/label", str(i), position=(0, 0, 0.25))
    return ctrl


def draw_rollout(sc, result) -> dict:
    """The rollout's imagined frames on blue frustums along its poses, the truth above them (green);
    returns the imagined frustums by step."""
    frustums = {}
    if result.truth is not None:
        sc.add_frame("/rollout/truth", show_axes=False)   # the truth row's one node (set_rollout_aside hides it)
    for i, pose in enumerate(result.poses):
        wxyz = yaw_wxyz(float(pose[2]))
        frustums[i] = sc.add_camera_frustum(
            f"/rollout/pred/{i}", fov=FOV, aspect=1.0, scale=0.3, color=(40, 90, 220),
            image=result.pred[0, i], **FRUSTUM_IMAGE, position=(pose[0], pose[1], EYE), wxyz=wxyz)
        if result.truth is not None:
            sc.add_camera_frustum(f"/rollout/truth/{i}", fov=FOV, aspect=1.0, scale=0.3, color=(30, 160, 60),
                                  image=result.truth[i], **FRUSTUM_IMAGE, position=(pose[0], pose[1], EYE + 0.75),
                                  wxyz=wxyz)
    sc.add_label("/rollout/label_pred", "imagined", position=(*result.poses[0][:2], EYE - 0.25))
    if result.truth is not None:
        sc.add_label("/rollout/label_truth", "truth", position=(*result.poses[0][:2], EYE + 1.1))
    return frustums


ROLLOUT_ASIDE = ("/rollout/truth", "/rollout/label_pred", "/rollout/label_truth")


def set_rollout_aside(sc, aside: bool) -> None:
    """Hide (``aside``) or show again the rollout's truth row and labels, so that planning's fan is seen: the
    labels stand at the start, where every candidate begins, and the truth row is the top layer seen from above.
    The imagined row stays (it is where a rolled-out candidate went); the timeline's panel still shows the truth."""
    for name in ROLLOUT_ASIDE:
        handle = sc.get_handle_by_name(name)
        if handle is not None:
            handle.visible = not aside


def highlight_frustum(frustums: dict, i: int) -> None:
    for j, f in frustums.items():
        f.color = (250, 200, 0) if j == i else (40, 90, 220)
        f.scale = 0.45 if j == i else 0.3


def draw_drive_camera(sc, pose, image, bumped: bool = False) -> None:
    """The drive's camera at ``pose``; a red disc on the ground under it while its last step bumped a wall."""
    sc.add_camera_frustum("/drive/cam", fov=FOV, aspect=1.0, scale=0.4, color=(240, 120, 20), image=image,
                          **FRUSTUM_IMAGE, position=(pose[0], pose[1], EYE), wxyz=yaw_wxyz(float(pose[2])))
    if bumped:
        sc.add_cylinder("/drive/bump", radius=ROBOT_RADIUS, height=0.05, color=ZONE_RED, opacity=0.8,
                        position=(float(pose[0]), float(pose[1]), 0.05))
    else:
        sc.remove_by_name("/drive/bump")


BEST_GOLD = (255, 215, 0)
# metres: a fan's lines thicker than the drawn path (0.04) and the frustums' (viser's 0.02), so they read beside them
FAN_THICKNESS, BEST_THICKNESS = 0.06, 0.1


def draw_fan(sc, root: str, start, candidates: list[Candidate], best: int, knobs: bool) -> dict:
    """A ranking's or a plan's candidates from ``start``: all but the best in one line-segments node, the best as a
    gold spline above them; with ``knobs``, a ball at each candidate's end, returned by index (to be made clickable).
    One node instead of a spline per candidate: the scene, redrawn in software WebGL, took 0.10-0.13 core at rest
    with a plan drawn instead of 0.19 (docs/performance.md)."""
    segs, cols, ends = [], [], {}
    for c in candidates:
        pts = np.concatenate([np.asarray(start)[None, :2], np.asarray(c.poses)[:, :2]], 0)
        is_best = c.index == best
        colour = BEST_GOLD if is_best else tuple(c.colour)
        if is_best:
            sc.add_spline_catmull_rom(f"{root}/best", ground_points(pts, 0.1), thickness=BEST_THICKNESS,
                                      color=colour, curve_type="catmullrom", tension=0.0)
        else:
            segs += [[[*a, 0.07], [*b, 0.07]] for a, b in zip(pts[:-1], pts[1:])]
            cols += [[colour, colour]] * (len(pts) - 1)
        if knobs:
            ends[c.index] = sc.add_icosphere(f"/fan_ends/{c.index}", radius=0.07 if is_best else 0.05,
                                                color=colour, position=(float(pts[-1, 0]), float(pts[-1, 1]), 0.1))
    if segs:
        sc.add_line_segments(f"{root}/lines", np.asarray(segs, np.float32), np.asarray(cols, np.uint8),
                             thickness=FAN_THICKNESS)
    return ends


NAV_ROUTE_RGB, NAV_PATH_RGB, NAV_BUMP_RGB = (240, 200, 40), (37, 99, 235), (220, 38, 38)


def draw_navigation(sc, route, poses, bumps) -> None:
    """A navigation (server.navigation_host): the route's nodes as small yellow balls, the path driven so far as
    one blue line-segments node just above the ground, and a red disc where it bumped a wall."""
    sc.add_point_cloud("/navigate/route", np.asarray([[x, y, 0.12] for x, y, *_ in route], np.float32),
                       np.tile(np.asarray(NAV_ROUTE_RGB, np.uint8), (len(route), 1)), point_size=0.12,
                       point_shape="circle")
    xy = np.asarray(poses, np.float64).reshape(-1, 3)[:, :2]
    if len(xy) > 1:
        segs = np.stack([np.c_[xy[:-1], np.full(len(xy) - 1, 0.09)], np.c_[xy[1:], np.full(len(xy) - 1, 0.09)]], 1)
        sc.add_line_segments("/navigate/path", segs.astype(np.float32),
                             np.tile(np.asarray(NAV_PATH_RGB, np.uint8), (len(segs), 2, 1)), thickness=FAN_THICKNESS)
    for i, (x, y, *_) in enumerate(bumps):
        sc.add_icosphere(f"/navigate/bumps/{i}", radius=0.1, color=NAV_BUMP_RGB, position=(float(x), float(y), 0.1))
