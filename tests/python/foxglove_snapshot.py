#!/usr/bin/env python3
"""Renders a "screenshot" PNG of the lfd live view from a running Foxglove WebSocket server.

For --secs seconds it collects the camera images (/camera/{cam}/image, foxglove.RawImage) with
their annotations (/camera/{cam}/annotations, foxglove.ImageAnnotations) and the /policy messages
(JSON), then composes one PNG: the camera images side by side with the annotations drawn on them
(circles, point lists, status texts, as the messages give them), and below them time plots of
each expert's `logdet_cov` and `share` from /policy, with axes and legends. Between the two it
draws the 3-D scene from /tf (foxglove.FrameTransforms, composed into each frame's pose in the
root frame `world`) and /scene (foxglove.SceneUpdate: cubes and cylinders, posed in their frames)
as two orthographic views at the same scale, front (x-z) and side (y-z): the arm as a polyline
through the frame origins of the chain up to the end effector, each frame's RGB axes, and the
entities' projected outlines (the convex hull of a cube's corners, of a cylinder's end circles).

  foxglove_snapshot.py --url ws://127.0.0.1:8765 --secs 3 --out view.png

The annotation drawn on an image is the one whose timestamp equals the image's (else the latest).
Prints `ready: connected` on stderr once connected and one JSON summary line on stdout. Exits 1
when an image or /policy never arrived (unless --allow-missing; a missing /tf or /scene is only
reported, in the summary's `missing_3d`), 3 on --timeout. Uses the protocol
code of foxglove_client.py (same directory) and Pillow.
"""
from __future__ import annotations

import argparse
import asyncio
import math
import os
import sys
import time

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
import foxglove_client as fc  # noqa: E402

from PIL import Image, ImageDraw, ImageFont  # noqa: E402

EXPERT_COLORS = [(31, 119, 180), (255, 127, 14), (44, 160, 44), (214, 39, 40), (148, 103, 189),
                 (140, 86, 75), (227, 119, 194), (127, 127, 127)]
BG = (24, 26, 31)
PANEL_BG = (36, 39, 46)
FG = (220, 222, 228)
GRID = (62, 66, 76)


def font(size: float):
    size = max(8, int(round(size)))
    try:
        return ImageFont.load_default(size=size)
    except TypeError:  # Pillow < 10.1: a fixed bitmap font
        return ImageFont.load_default()


def rgba(color, default=(255, 255, 255, 255)):
    """A foxglove.Color (0..1 floats) as an RGBA tuple of 0..255."""
    if color is None:
        return default
    return tuple(max(0, min(255, int(round(c * 255)))) for c in (color.r, color.g, color.b, color.a))


# ----------------------------------------------------------------------------------------------
# Collection


class Collected:
    def __init__(self, cams):
        self.cams = cams
        self.image: dict[str, fc.Decoded] = {}
        self.ann_by_stamp: dict[str, dict[int, fc.Decoded]] = {c: {} for c in cams}
        self.ann_latest: dict[str, fc.Decoded] = {}
        self.policy: list[tuple[int, dict]] = []
        self.counts: dict[str, int] = {}
        # /tf: the latest transform of each child frame, {child: (parent, FrameTransform)}
        self.tf: dict[str, tuple[str, object]] = {}
        self.tf_stamp: int | None = None
        # /scene: the live entities by id (SceneUpdate deletions applied), and the latest stamp
        self.entities: dict[str, object] = {}
        self.scene_stamp: int | None = None

    def add_tf(self, msg) -> None:
        for t in msg.transforms:
            self.tf[t.child_frame_id] = (t.parent_frame_id, t)
            stamp = fc.timestamp_ns(t)
            if stamp is not None:
                self.tf_stamp = stamp

    def add_scene(self, msg) -> None:
        for dl in msg.deletions:
            kind = type(dl).Type.Name(dl.type) if hasattr(type(dl), "Type") else str(dl.type)
            if kind == "ALL":
                self.entities.clear()
            else:
                self.entities.pop(dl.id, None)
        for e in msg.entities:
            self.entities[e.id] = e
            stamp = fc.timestamp_ns(e)
            if stamp is not None:
                self.scene_stamp = stamp

    def annotations_for(self, cam):
        img = self.image.get(cam)
        if img is not None:
            stamp = fc.timestamp_ns(img.message)
            ann = self.ann_by_stamp[cam].get(stamp)
            if ann is not None:
                return ann, True
        return self.ann_latest.get(cam), False


async def collect(args) -> Collected:
    cams = fc.split_topics(args.cams)
    topics = {}
    for cam in cams:
        topics[f"/camera/{cam}/image"] = ("image", cam)
        topics[f"/camera/{cam}/annotations"] = ("ann", cam)
    topics[args.policy_topic] = ("policy", None)
    topics[args.tf_topic] = ("tf", None)
    topics[args.scene_topic] = ("scene", None)
    got = Collected(cams)
    client = fc.FoxgloveClient(args.url, args.subprotocol)
    fc.PROGRESS["state"] = f"connecting to {args.url}"
    await client.connect()
    fc.PROGRESS["client"] = client
    fc.ready("connected")
    subscribed: dict[str, int] = {}
    try:
        fc.PROGRESS["state"] = "waiting for serverInfo"
        await client.wait_server_info()

        async def subscribe_new():
            avail = client.topics()
            todo = [avail[t] for t in topics if t in avail and subscribed.get(t) != avail[t].id]
            if todo:
                await client.subscribe(todo)
                for ch in todo:
                    subscribed[ch.topic] = ch.id

        await subscribe_new()
        fc.PROGRESS["state"] = f"collecting for {args.secs}s"
        fc.PROGRESS["counts"] = got.counts
        end = time.monotonic() + args.secs
        while (left := end - time.monotonic()) > 0:
            try:
                ev = await client.recv(timeout=left)
            except asyncio.TimeoutError:
                break
            if ev[0] == "advertise":
                await subscribe_new()
            elif ev[0] == "message":
                _, sub_id, log_time, payload = ev
                ch = client.subscriptions.get(sub_id)
                if ch is None or ch.topic not in topics:
                    continue
                kind, cam = topics[ch.topic]
                d = fc.decode_payload(ch, log_time, payload)
                got.counts[ch.topic] = got.counts.get(ch.topic, 0) + 1
                if kind == "image":
                    got.image[cam] = d
                elif kind == "ann":
                    got.ann_latest[cam] = d
                    stamp = fc.timestamp_ns(d.message)
                    if stamp is not None:
                        by = got.ann_by_stamp[cam]
                        by[stamp] = d
                        if len(by) > 200:
                            for k in sorted(by)[: len(by) - 200]:
                                del by[k]
                elif kind == "policy" and isinstance(d.message, dict):
                    got.policy.append((log_time, d.message))
                elif kind == "tf" and hasattr(d.message, "transforms"):
                    got.add_tf(d.message)
                elif kind == "scene" and hasattr(d.message, "entities"):
                    got.add_scene(d.message)
    finally:
        await client.close()
    return got


# ----------------------------------------------------------------------------------------------
# Drawing: images with annotations


def draw_camera(cam: str, got: Collected, width: int, title_font) -> Image.Image:
    img_dec = got.image.get(cam)
    ann, matched = got.annotations_for(cam)
    header = 24
    if img_dec is None:
        h = int(width * 0.75)
        tile = Image.new("RGB", (width, h + header), PANEL_BG)
        d = ImageDraw.Draw(tile)
        d.text((8, 4), f"/camera/{cam}/image", fill=FG, font=title_font)
        d.text((width // 2, header + h // 2), "no image received", fill=(230, 120, 120), font=title_font, anchor="mm")
        return tile
    w, h, mode, px = fc.raw_image_to_pixels(img_dec.message)
    base = Image.frombytes(mode, (w, h), px).convert("RGBA")
    scale = width / w
    out_h = max(1, int(round(h * scale)))
    base = base.resize((width, out_h), Image.NEAREST if scale >= 2 else Image.BILINEAR)
    overlay = Image.new("RGBA", base.size, (0, 0, 0, 0))
    d = ImageDraw.Draw(overlay)
    if ann is not None:
        draw_annotations(d, ann.message, scale, max_font=max(14.0, width / 24))
    base = Image.alpha_composite(base, overlay).convert("RGB")
    tile = Image.new("RGB", (width, out_h + header), PANEL_BG)
    tile.paste(base, (0, header))
    td = ImageDraw.Draw(tile)
    note = "no annotations" if ann is None else ("annotations: same stamp" if matched else "annotations: latest, stamp differs")
    td.text((8, 4), f"/camera/{cam}/image  {w}x{h} {img_dec.message.encoding}  {note}", fill=FG, font=title_font)
    return tile


def draw_annotations(d: ImageDraw.ImageDraw, ann, scale: float, max_font: float = 24) -> None:
    def pt(p):
        return (p.x * scale, p.y * scale)

    for c in ann.circles:
        cx, cy = pt(c.position)
        r = c.diameter * scale / 2
        width = max(1, int(round(c.thickness * scale))) if c.thickness > 0 else 0
        fill = rgba(c.fill_color, (0, 0, 0, 0)) if c.HasField("fill_color") else None
        if fill is not None and fill[3] == 0:
            fill = None
        outline = rgba(c.outline_color) if c.HasField("outline_color") else None
        d.ellipse([cx - r, cy - r, cx + r, cy + r], fill=fill, outline=outline if width else None, width=width)
    for p in ann.points:
        pts = [pt(q) for q in p.points]
        if not pts:
            continue
        width = max(1, int(round((p.thickness or 1) * scale)))
        colors = [rgba(c) for c in p.outline_colors]
        base_color = rgba(p.outline_color) if p.HasField("outline_color") else (255, 255, 255, 255)

        def color(i):
            return colors[i] if i < len(colors) else base_color

        kind = type(p).Type.Name(p.type) if hasattr(type(p), "Type") else str(p.type)
        if kind == "POINTS":
            for i, (x, y) in enumerate(pts):
                r = width
                d.ellipse([x - r, y - r, x + r, y + r], fill=color(i))
        elif kind == "LINE_LIST":
            for i in range(0, len(pts) - 1, 2):
                d.line([pts[i], pts[i + 1]], fill=color(i), width=width)
        else:  # LINE_STRIP, LINE_LOOP
            seq = pts + ([pts[0]] if kind == "LINE_LOOP" else [])
            if kind == "LINE_LOOP" and p.HasField("fill_color") and rgba(p.fill_color)[3] > 0:
                d.polygon(pts, fill=rgba(p.fill_color))
            for i in range(len(seq) - 1):
                d.line([seq[i], seq[i + 1]], fill=color(i), width=width)
    for t in ann.texts:
        # Foxglove: position is the bottom-left origin of the label; font_size is in image pixels
        # (capped here, so that a label on a small image that is scaled up stays legible).
        f = font(min((t.font_size or 12) * scale, max_font))
        x, y = pt(t.position)
        box = d.textbbox((x, y), t.text, font=f, anchor="ld")
        if t.HasField("background_color") and rgba(t.background_color)[3] > 0:
            d.rectangle([box[0] - 2, box[1] - 2, box[2] + 2, box[3] + 2], fill=rgba(t.background_color))
        d.text((x, y), t.text, font=f, anchor="ld",
               fill=rgba(t.text_color) if t.HasField("text_color") else (255, 255, 255, 255))


# ----------------------------------------------------------------------------------------------
# Drawing: the 3-D scene (/tf + /scene) in two orthographic views

SCENE_TITLE = "/tf + /scene (orthographic, drawn by foxglove_snapshot.py)"
WORLD_FRAME = "world"
EE_FRAME = "panda_ee"
AXIS_COLORS = ((230, 60, 60), (60, 200, 60), (70, 120, 255))  # x red, y green, z blue
ARM_COLOR = (150, 152, 158)
GRID_MAJOR = (92, 97, 110)
TICK_M = 0.1  # grid spacing (metres)
AXIS_LEN_M = 0.05  # length of each frame's axes (metres)


def quat_matrix(q) -> list[list[float]]:
    """The rotation matrix of a foxglove.Quaternion (x, y, z, w; normalised here)."""
    x, y, z, w = (q.x, q.y, q.z, q.w) if q is not None else (0.0, 0.0, 0.0, 1.0)
    n = math.sqrt(x * x + y * y + z * z + w * w)
    if not n > 1e-12:
        x, y, z, w, n = 0.0, 0.0, 0.0, 1.0, 1.0
    x, y, z, w = x / n, y / n, z / n, w / n
    return [[1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
            [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
            [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)]]


def vec(v) -> list[float]:
    return [v.x, v.y, v.z] if v is not None else [0.0, 0.0, 0.0]


def mat_vec(r, v):
    return [r[i][0] * v[0] + r[i][1] * v[1] + r[i][2] * v[2] for i in range(3)]


def mat_mul(a, b):
    return [[sum(a[i][k] * b[k][j] for k in range(3)) for j in range(3)] for i in range(3)]


def compose_pose(a, b):
    """a * b for poses (R, t): b given in a's frame."""
    ra, ta = a
    rb, tb = b
    return mat_mul(ra, rb), [p + q for p, q in zip(mat_vec(ra, tb), ta)]


def apply_pose(pose, p):
    r, t = pose
    return [a + b for a, b in zip(mat_vec(r, p), t)]


IDENTITY = ([[1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0]], [0.0, 0.0, 0.0])


def world_poses(tf: dict) -> tuple[dict, dict]:
    """Each frame's pose in its root ({frame: (R, t)}) and its root ({frame: root}), composing the
    /tf chain parent by parent. A frame that is nobody's child (e.g. `world`) is a root."""
    poses: dict[str, tuple] = {}
    roots: dict[str, str] = {}

    def resolve(frame, stack=()):
        if frame in poses:
            return poses[frame]
        if frame not in tf or frame in stack:  # a root (or a cycle, cut here)
            poses[frame], roots[frame] = IDENTITY, frame
            return IDENTITY
        parent, t = tf[frame]
        pp = resolve(parent, stack + (frame,))
        poses[frame] = compose_pose(pp, (quat_matrix(t.rotation), vec(t.translation)))
        roots[frame] = roots[parent]
        return poses[frame]

    for child, (parent, _) in tf.items():
        resolve(child)
        resolve(parent)
    return poses, roots


def arm_chain(tf: dict) -> list[str]:
    """The frames from the root to the end effector (`panda_ee`, else the deepest frame)."""
    def chain(frame):
        out, seen = [frame], {frame}
        while frame in tf and tf[frame][0] not in seen:
            frame = tf[frame][0]
            out.append(frame)
            seen.add(frame)
        return out[::-1]

    if not tf:
        return []
    if EE_FRAME in tf:
        return chain(EE_FRAME)
    return max((chain(f) for f in tf), key=len)


def convex_hull(pts):
    pts = sorted(set((round(x, 9), round(y, 9)) for x, y in pts))
    if len(pts) <= 2:
        return pts

    def cross(o, a, b):
        return (a[0] - o[0]) * (b[1] - o[1]) - (a[1] - o[1]) * (b[0] - o[0])

    lower, upper = [], []
    for p in pts:
        while len(lower) >= 2 and cross(lower[-2], lower[-1], p) <= 0:
            lower.pop()
        lower.append(p)
    for p in reversed(pts):
        while len(upper) >= 2 and cross(upper[-2], upper[-1], p) <= 0:
            upper.pop()
        upper.append(p)
    return lower[:-1] + upper[:-1]


def primitive_points(kind: str, prim, frame_pose, n: int = 32):
    """World points whose convex hull is the primitive: a cube's 8 corners, or points on a
    cylinder's two end circles (with its bottom/top scales); plus the primitive's pose."""
    pose = frame_pose
    if prim.HasField("pose"):
        pose = compose_pose(frame_pose, (quat_matrix(prim.pose.orientation if prim.pose.HasField("orientation") else None),
                                         vec(prim.pose.position if prim.pose.HasField("position") else None)))
    sx, sy, sz = vec(prim.size) if prim.HasField("size") else (1.0, 1.0, 1.0)
    local = []
    if kind == "cube":
        for i in range(8):
            local.append([(0.5 if i & 1 else -0.5) * sx, (0.5 if i & 2 else -0.5) * sy, (0.5 if i & 4 else -0.5) * sz])
    else:
        bs = prim.bottom_scale if prim.bottom_scale or prim.top_scale else 1.0
        ts = prim.top_scale if prim.bottom_scale or prim.top_scale else 1.0
        for z, sc in ((-0.5 * sz, bs), (0.5 * sz, ts)):
            for k in range(n):
                a = 2 * math.pi * k / n
                local.append([0.5 * sx * sc * math.cos(a), 0.5 * sy * sc * math.sin(a), z])
    return [apply_pose(pose, p) for p in local], pose


class Scene3D:
    """The /tf frames and /scene primitives resolved into the world."""

    def __init__(self, got: Collected):
        self.poses, self.roots = world_poses(got.tf)
        self.chain = arm_chain(got.tf)
        self.root = self.chain[0] if self.chain else WORLD_FRAME
        self.prims = []  # (entity id, kind, [world points], color, pose)
        self.unplaced = []  # entities whose frame is not in /tf
        for eid, e in sorted(got.entities.items()):
            frame = e.frame_id or self.root
            if frame in self.poses and self.roots.get(frame) == self.root:
                fpose = self.poses[frame]
            elif frame == self.root or not self.poses:
                fpose = IDENTITY
            else:
                self.unplaced.append(f"{eid} ({frame})")
                continue
            for kind, prims in (("cube", e.cubes), ("cylinder", e.cylinders)):
                for p in prims:
                    pts, pose = primitive_points(kind, p, fpose)
                    color = rgba(p.color, (200, 200, 200, 255)) if p.HasField("color") else (200, 200, 200, 255)
                    self.prims.append((eid, kind, pts, color, pose))
        self.frames = [f for f in self.poses if self.roots.get(f) == self.root]

    def origin(self, frame):
        return self.poses[frame][1]

    def bounds(self):
        pts = [[0.0, 0.0, 0.0]]
        for f in self.frames:
            r, t = self.poses[f]
            pts.append(t)
            pts.extend(apply_pose((r, t), [AXIS_LEN_M if i == j else 0.0 for j in range(3)]) for i in range(3))
        for _, _, ps, _, _ in self.prims:
            pts.extend(ps)
        lo = [min(p[i] for p in pts) for i in range(3)]
        hi = [max(p[i] for p in pts) for i in range(3)]
        out = []
        for a, b in zip(lo, hi):
            a = math.floor((a - 0.03) / TICK_M) * TICK_M
            b = math.ceil((b + 0.03) / TICK_M) * TICK_M
            if b - a < 0.4:  # at least 0.4 m per axis, centred
                c = 0.5 * (a + b)
                a, b = math.floor((c - 0.2) / TICK_M + 1e-9) * TICK_M, math.ceil((c + 0.2) / TICK_M - 1e-9) * TICK_M
            out.append((a, b))
        return out


def draw_view(img: Image.Image, scene: Scene3D, box, h_axis: int, rng_h, rng_z, scale: float,
              title: str) -> None:
    """One orthographic view: world axis h_axis (0 x, 1 y) to the right, z up, in box."""
    d = ImageDraw.Draw(img, "RGBA")
    x0, y0, x1, y1 = box
    lf, tf_ = font(12), font(14)
    left, top = x0 + 50, y0 + 40
    right = left + (rng_h[1] - rng_h[0]) * scale
    bottom = top + (rng_z[1] - rng_z[0]) * scale
    names = "xyz"
    depth_axis = 1 if h_axis == 0 else 0
    # the viewer looks along +y at the front view (x right), along -x at the side view (y right)
    depth_sign = 1.0 if h_axis == 0 else -1.0

    def P(p):
        return (left + (p[h_axis] - rng_h[0]) * scale, bottom - (p[2] - rng_z[0]) * scale)

    def depth(p):
        return depth_sign * p[depth_axis]

    d.rectangle([x0, y0, x1, y1], fill=(30, 32, 38))
    d.text((x0 + 8, y0 + 5), title, fill=FG, font=tf_)
    # grid with 0.1 m ticks, labelled in metres (every tick, or every other one when crowded)
    every = 1 if TICK_M * scale >= 34 else (2 if TICK_M * scale >= 17 else 5)
    for axis_rng, is_h in ((rng_h, True), (rng_z, False)):
        n0, n1 = round(axis_rng[0] / TICK_M), round(axis_rng[1] / TICK_M)
        for k in range(n0, n1 + 1):
            v = k * TICK_M
            col = GRID_MAJOR if k == 0 else GRID
            if is_h:
                xx = left + (v - rng_h[0]) * scale
                d.line([(xx, top), (xx, bottom)], fill=col, width=2 if k == 0 else 1)
                d.line([(xx, bottom), (xx, bottom + 4)], fill=FG)
                if k % every == 0:
                    d.text((xx, bottom + 6), f"{v:.1f}" if k else "0", fill=FG, font=lf, anchor="mt")
            else:
                yy = bottom - (v - rng_z[0]) * scale
                d.line([(left, yy), (right, yy)], fill=col, width=2 if k == 0 else 1)
                d.line([(left - 4, yy), (left, yy)], fill=FG)
                if k % every == 0:
                    d.text((left - 6, yy), f"{v:.1f}" if k else "0", fill=FG, font=lf, anchor="rm")
    d.rectangle([left, top, right, bottom], outline=FG)
    d.text(((left + right) / 2, bottom + 22), f"{names[h_axis]} [m]", fill=FG, font=lf, anchor="mt")
    d.text((left, top - 4), "z [m]", fill=FG, font=lf, anchor="mb")

    # scene primitives, far ones first: the hull filled translucent, outlined in the colour
    prims = sorted(scene.prims, key=lambda pr: -depth(pr[4][1]))
    labels: dict[str, tuple] = {}  # entity id: (its projected extent, colour)
    for eid, kind, pts, color, pose in prims:
        hull = convex_hull([P(p) for p in pts])
        fill = (color[0], color[1], color[2], 90)
        outline = (color[0], color[1], color[2], 255)
        if len(hull) >= 3:
            d.polygon(hull, fill=fill, outline=outline, width=2)
        elif hull:
            d.line(hull + hull[:1], fill=outline, width=2)
        if hull:
            ext = (min(p[0] for p in hull), max(p[0] for p in hull), min(p[1] for p in hull))
            light = tuple(int(c + 0.45 * (255 - c)) for c in color[:3])  # legible on the dark ground
            if eid in labels:
                old = labels[eid][0]
                ext = (min(old[0], ext[0]), max(old[1], ext[1]), min(old[2], ext[2]))
                light = max(labels[eid][1], light, key=sum)
            labels[eid] = (ext, light)
    # the arm: a thick grey polyline through the frame origins of the chain, joints as dots
    chain_pts = [P(scene.origin(f)) for f in scene.chain]
    if len(chain_pts) >= 2:
        d.line(chain_pts, fill=ARM_COLOR, width=7, joint="curve")
    for q in chain_pts:
        d.ellipse([q[0] - 4, q[1] - 4, q[0] + 4, q[1] + 4], fill=(205, 207, 212), outline=(60, 62, 68))
    # every frame's axes (x red, y green, z blue), drawn far to near
    for f in sorted(scene.frames, key=lambda f: -depth(scene.origin(f))):
        r, t = scene.poses[f]
        o = P(t)
        tips = [(i, apply_pose((r, t), [AXIS_LEN_M if i == j else 0.0 for j in range(3)])) for i in range(3)]
        for i, tip in sorted(tips, key=lambda it: -depth(it[1])):
            d.line([o, P(tip)], fill=AXIS_COLORS[i], width=2)
    # labels: the end effector, the base, then each entity, each at the first of its candidate
    # places that stays inside the axes and overlaps no label placed before it
    placed: list[tuple] = []

    def place(text, color, candidates):
        boxes = [(xy, anchor, d.textbbox(xy, text, font=lf, anchor=anchor)) for xy, anchor in candidates]

        def fits(b):
            inside = b[0] >= left + 2 and b[2] <= right - 2 and b[1] >= top + 2 and b[3] <= bottom - 2
            return inside and not any(b[0] < o[2] and o[0] < b[2] and b[1] < o[3] and o[1] < b[3] for o in placed)

        xy, anchor, box = next((c for c in boxes if fits(c[2])), boxes[0])
        placed.append((box[0] - 2, box[1] - 1, box[2] + 2, box[3] + 1))
        d.rectangle(placed[-1], fill=(30, 32, 38, 170))  # legible over the drawing
        d.text(xy, text, fill=color, font=lf, anchor=anchor)

    if scene.chain:
        ee = scene.chain[-1]
        q = P(scene.origin(ee))
        d.ellipse([q[0] - 7, q[1] - 7, q[0] + 7, q[1] + 7], outline=(255, 220, 60), width=3)
        place(ee, (255, 220, 60), [((q[0] - 10, q[1] + 2), "rt"), ((q[0] + 10, q[1] + 2), "lt"),
                                   ((q[0] - 10, q[1] - 2), "rb"), ((q[0] + 10, q[1] - 2), "lb")])
        base = next((f for f in scene.chain if f != scene.root), None)
        if base is not None:
            q = P(scene.origin(base))
            place(base, FG, [((q[0] - 4, q[1] + 6), "rt"), ((q[0] + 4, q[1] + 6), "lt")])
    for eid, ((hx0, hx1, hy0), color) in labels.items():
        hy1 = max(p[1] for pr in prims if pr[0] == eid for p in (P(v) for v in pr[2]))
        cx = 0.5 * (hx0 + hx1)
        place(eid, color, [((hx1 + 4, hy0), "lt"), ((hx0 - 4, hy0), "rt"), ((hx1 + 4, hy1), "lb"),
                           ((hx0 - 4, hy1), "rb"), ((cx, hy1 + 4), "mt"), ((cx, hy0 - 4), "mb")])


def draw_scene3d(got: Collected, width: int, max_plot_h: int = 460) -> Image.Image:
    """The /tf + /scene tile: front (x-z) and side (y-z) orthographic views at one scale."""
    header = 46
    scene = Scene3D(got)
    title_font, lf = font(15), font(12)
    if not scene.frames and not scene.prims:
        tile = Image.new("RGB", (width, header + 80), PANEL_BG)
        d = ImageDraw.Draw(tile)
        d.text((10, 6), SCENE_TITLE, fill=FG, font=title_font)
        d.text((width // 2, header + 30), "nothing received on /tf or /scene", fill=(230, 120, 120),
               font=title_font, anchor="mm")
        return tile
    (bx, by, bz) = scene.bounds()
    gap, margin_w, margin_h = 14, 50 + 14, 40 + 40  # per view: left/right, top/bottom (pixels)
    avail_w = width - 2 * gap - 2 * margin_w - gap
    scale = min(avail_w / ((bx[1] - bx[0]) + (by[1] - by[0])), max_plot_h / (bz[1] - bz[0]))
    wf = int(math.ceil((bx[1] - bx[0]) * scale)) + margin_w
    ws = int(math.ceil((by[1] - by[0]) * scale)) + margin_w
    hv = int(math.ceil((bz[1] - bz[0]) * scale)) + margin_h
    tile = Image.new("RGB", (width, header + hv + gap), PANEL_BG)
    d = ImageDraw.Draw(tile)
    d.text((10, 6), SCENE_TITLE, fill=FG, font=title_font)
    info = [f"{len(scene.frames)} frames in {scene.root}"]
    if got.tf_stamp is not None:
        info.append(f"/tf stamp {got.tf_stamp / 1e9:.3f} s")
    if scene.chain:
        ee = scene.origin(scene.chain[-1])
        info.append(f"{scene.chain[-1]} at ({ee[0]:.3f}, {ee[1]:.3f}, {ee[2]:.3f}) m")
    ents = sorted({p[0] for p in scene.prims})
    info.append("entities: " + (", ".join(ents) if ents else "none"))
    if scene.unplaced:
        info.append("not placed (frame not in /tf): " + ", ".join(scene.unplaced))
    info.append(f"scale {scale:.0f} px/m, grid {TICK_M:g} m")
    d.text((10, 26), "   ".join(info), fill=(170, 174, 184), font=lf)
    x = (width - (wf + gap + ws)) // 2
    draw_view(tile, scene, (x, header, x + wf, header + hv), 0, bx, bz, scale,
              "front: x-z (seen from -y)")
    x += wf + gap
    draw_view(tile, scene, (x, header, x + ws, header + hv), 1, by, bz, scale,
              "side: y-z (seen from +x)")
    return tile


def scene3d_summary(got: Collected) -> dict:
    scene = Scene3D(got)
    ee = scene.origin(scene.chain[-1]) if scene.chain else None
    return {"frames": len(scene.frames), "chain": scene.chain,
            "ee_world": [round(v, 4) for v in ee] if ee else None,
            "entities": sorted({p[0] for p in scene.prims}), "unplaced": scene.unplaced,
            "tf_stamp_ns": got.tf_stamp, "scene_stamp_ns": got.scene_stamp}


# ----------------------------------------------------------------------------------------------
# Drawing: time plots


def nice_ticks(lo: float, hi: float, n: int = 5) -> list[float]:
    if not (math.isfinite(lo) and math.isfinite(hi)):
        return []
    if hi <= lo:
        hi = lo + 1.0
    raw = (hi - lo) / max(1, n)
    mag = 10 ** math.floor(math.log10(raw))
    step = min((m * mag for m in (0.5, 1, 2, 2.5, 5, 10)), key=lambda st: abs((hi - lo) / st - n))
    start = math.ceil(lo / step) * step
    ticks = []
    v = start
    while v <= hi + step * 1e-9:
        ticks.append(round(v, 12))
        v += step
    return ticks


def fmt(v: float) -> str:
    if v == 0:
        return "0"
    a = abs(v)
    if a >= 1e4 or a < 1e-3:
        return f"{v:.2g}"
    return f"{v:.4g}"


def draw_plot(img: Image.Image, box, series: dict, title: str, ylabel: str, xlabel: str,
              fixed_range=None) -> None:
    """Line plot of series {label: [(x, y|None), ...]} into box (x0, y0, x1, y1) of img."""
    d = ImageDraw.Draw(img)
    x0, y0, x1, y1 = box
    d.rectangle(box, fill=PANEL_BG)
    tf, lf = font(15), font(12)
    d.text((x0 + 10, y0 + 6), title, fill=FG, font=tf)
    left, right, top, bottom = x0 + 70, x1 - 16, y0 + 32, y1 - 42
    xs = [x for pts in series.values() for x, y in pts if y is not None]
    ys = [y for pts in series.values() for x, y in pts if y is not None and math.isfinite(y)]
    if not ys:
        d.text(((left + right) / 2, (top + bottom) / 2), "no data", fill=(230, 120, 120), font=tf, anchor="mm")
        return
    xmin, xmax = min(xs), max(xs)
    if xmax - xmin < 1e-9:
        xmax = xmin + 1.0
    if fixed_range:
        ymin, ymax = fixed_range
    else:
        ymin, ymax = min(ys), max(ys)
        pad = (ymax - ymin) * 0.08 or max(abs(ymin) * 0.1, 0.1)
        ymin, ymax = ymin - pad, ymax + pad

    def X(x):
        return left + (x - xmin) / (xmax - xmin) * (right - left)

    def Y(y):
        return bottom - (y - ymin) / (ymax - ymin) * (bottom - top)

    for t in nice_ticks(ymin, ymax, 5):
        if ymin <= t <= ymax:
            yy = Y(t)
            d.line([(left, yy), (right, yy)], fill=GRID)
            d.line([(left - 5, yy), (left, yy)], fill=FG)
            d.text((left - 8, yy), fmt(t), fill=FG, font=lf, anchor="rm")
    for t in nice_ticks(xmin, xmax, 8):
        if xmin <= t <= xmax:
            xx = X(t)
            d.line([(xx, top), (xx, bottom)], fill=GRID)
            d.line([(xx, bottom), (xx, bottom + 5)], fill=FG)
            d.text((xx, bottom + 8), fmt(t), fill=FG, font=lf, anchor="mt")
    d.line([(left, top), (left, bottom), (right, bottom)], fill=FG, width=1)
    d.text(((left + right) / 2, y1 - 6), xlabel, fill=FG, font=lf, anchor="md")
    d.text((x0 + 10, (top + bottom) / 2), ylabel, fill=FG, font=lf, anchor="lm")
    for i, (label, pts) in enumerate(series.items()):
        color = EXPERT_COLORS[i % len(EXPERT_COLORS)]
        seg = []
        for x, y in pts + [(None, None)]:
            if y is None or x is None or not math.isfinite(y):
                if len(seg) >= 2:
                    d.line(seg, fill=color, width=2)
                elif len(seg) == 1:
                    d.ellipse([seg[0][0] - 2, seg[0][1] - 2, seg[0][0] + 2, seg[0][1] + 2], fill=color)
                seg = []
            else:
                seg.append((X(x), Y(min(max(y, ymin), ymax))))
    # legend, top right inside the axes
    labels = list(series)
    widths = [d.textbbox((0, 0), f"{lab}  {fmt_last(series[lab])}", font=lf)[2] for lab in labels]
    lw = max(widths) + 40
    lx, ly = right - lw - 6, top + 6
    d.rectangle([lx, ly, lx + lw, ly + 18 * len(labels) + 6], fill=(30, 32, 38), outline=GRID)
    for i, lab in enumerate(labels):
        color = EXPERT_COLORS[i % len(EXPERT_COLORS)]
        yy = ly + 12 + 18 * i
        d.line([(lx + 8, yy), (lx + 28, yy)], fill=color, width=3)
        d.text((lx + 34, yy), f"{lab}  {fmt_last(series[lab])}", fill=FG, font=lf, anchor="lm")


def fmt_last(pts) -> str:
    for _, y in reversed(pts):
        if y is not None:
            return f"(last {fmt(y)})"
    return "(no value)"


def policy_series(policy: list[tuple[int, dict]], field: str) -> dict:
    if not policy:
        return {}
    t0 = policy[0][0]
    names: list[str] = ["im", "cs", "oc"]  # the SPEC's experts first, in its order; others after
    for _, m in policy:
        for k in (m.get("experts") or {}):
            if k not in names:
                names.append(k)
    seen = {k for _, m in policy for k in (m.get("experts") or {})}
    names = [k for k in names if k in seen]
    out = {}
    for k in names:
        pts = []
        for t, m in policy:
            e = (m.get("experts") or {}).get(k)
            v = e.get(field) if isinstance(e, dict) else None
            pts.append(((t - t0) / 1e9, float(v) if isinstance(v, (int, float)) else None))
        out[k] = pts
    return out


def compose(got: Collected, args) -> Image.Image:
    tile_w = args.tile_width
    title_font = font(13)
    tiles = [draw_camera(cam, got, tile_w, title_font) for cam in got.cams]
    gap = 12
    width = max(900, len(tiles) * tile_w + (len(tiles) + 1) * gap)
    tiles_h = max((t.height for t in tiles), default=0)
    scene = draw_scene3d(got, width - 2 * gap)
    plot_h = 300
    header = 34
    height = header + tiles_h + gap + scene.height + gap + 2 * (plot_h + gap) + gap
    img = Image.new("RGB", (width, height), BG)
    d = ImageDraw.Draw(img)
    last = got.policy[-1][1] if got.policy else {}
    summary = (f"lfd view  {args.url}  tick {last.get('tick', '-')}  task {last.get('task', '-')}  "
               f"combination {last.get('combination', '-')}  mode {last.get('mode', '-')}"
               + (f"  safe: {last.get('safe_reason')}" if last.get("safe_reason") else ""))
    d.text((gap, 9), summary, fill=FG, font=font(15))
    x = gap
    for t in tiles:
        img.paste(t, (x, header))
        x += t.width + gap
    y = header + tiles_h + gap
    img.paste(scene, (gap, y))
    y += scene.height + gap
    n = len(got.policy)
    span = (got.policy[-1][0] - got.policy[0][0]) / 1e9 if n > 1 else 0.0
    draw_plot(img, (gap, y, width - gap, y + plot_h), policy_series(got.policy, "logdet_cov"),
              f"{args.policy_topic} experts.*.logdet_cov  ({n} messages over {span:.1f} s)",
              "logdet", "time since first /policy message [s]")
    y += plot_h + gap
    draw_plot(img, (gap, y, width - gap, y + plot_h), policy_series(got.policy, "share"),
              f"{args.policy_topic} experts.*.share", "share", "time since first /policy message [s]",
              fixed_range=(0.0, 1.0))
    return img


async def snapshot(args) -> int:
    got = await collect(args)
    missing = [f"/camera/{c}/image" for c in got.cams if c not in got.image]
    if not got.policy:
        missing.append(args.policy_topic)
    missing_3d = ([args.tf_topic] if not got.tf else []) + ([args.scene_topic] if not got.entities else [])
    img = compose(got, args)
    out_dir = os.path.dirname(os.path.abspath(args.out))
    os.makedirs(out_dir, exist_ok=True)
    tmp = args.out + ".tmp.png"
    img.save(tmp)
    os.replace(tmp, args.out)
    cams = {}
    for c in got.cams:
        ann, matched = got.annotations_for(c)
        im = got.image.get(c)
        cams[c] = {"stamp_ns": fc.timestamp_ns(im.message) if im else None,
                   "annotations": ann is not None, "annotations_same_stamp": matched,
                   "circles": len(ann.message.circles) if ann else 0,
                   "texts": [t.text for t in ann.message.texts] if ann else []}
    fc.emit({"event": "snapshot", "out": args.out, "size": list(img.size), "cameras": cams,
             "policy_messages": len(got.policy), "counts": got.counts, "missing": missing,
             "scene3d": scene3d_summary(got), "missing_3d": missing_3d})
    if missing and not args.allow_missing:
        print(f"error: nothing received on {', '.join(missing)} in {args.secs}s (picture written anyway)",
              file=sys.stderr, flush=True)
        return fc.EXIT_FAILURE
    return 0


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--url", required=True, help="ws://127.0.0.1:PORT")
    p.add_argument("--secs", type=float, default=3.0, help="seconds to collect (default 3)")
    p.add_argument("--out", required=True, help="PNG to write")
    p.add_argument("--timeout", type=float, default=60.0, help="overall limit in seconds")
    p.add_argument("--cams", default="cam1,cam2")
    p.add_argument("--policy-topic", default="/policy")
    p.add_argument("--tf-topic", default="/tf", help="foxglove.FrameTransforms of the 3-D view")
    p.add_argument("--scene-topic", default="/scene", help="foxglove.SceneUpdate of the 3-D view")
    p.add_argument("--tile-width", type=int, default=480, help="width of each camera image in the PNG")
    p.add_argument("--subprotocol", default=fc.SUBPROTOCOL_V1, choices=[fc.SUBPROTOCOL_V1, fc.SUBPROTOCOL_V1_1])
    p.add_argument("--allow-missing", action="store_true", help="exit 0 even when a topic sent nothing")
    args = p.parse_args(argv)
    return fc.run(snapshot, args)


if __name__ == "__main__":
    sys.exit(main())
