"""Vectorised ray caster: z-depth and view-independent textured colour for every pixel at once.

For a camera-to-world pose ``(R, o)`` the ray of pixel (col, row) is
``o + t R [(col - cx) / fx, (row - cy) / fy, 1]``; with that scaling the ray parameter ``t`` *is*
the z-depth along the optical axis (what TartanAir stores), not the ray length.

1. Every ray leaves the enclosing box (the camera is inside it): the exit distance over the three
   axes gives a depth and a face for all pixels.
2. Obstacles (boxes by the slab test, vertical cylinders by the quadratic) are visited front to
   back; each only over the pixel rectangle its bounding box projects to (clipped at a near
   plane), and skipped when everything there is already nearer than the obstacle can be.
3. Colour: the hit point gives (u, v) on its face, hence atlas coordinates; the mip level comes
   from the pixel footprint on the surface (``t / (f sqrt|d . n|)`` metres with the un-normalised
   direction d), and the colour is a trilinear atlas lookup times the face's fixed shade factor.
   Nothing depends on the viewing direction except which texels a pixel covers.

With ``distortion`` (OpenCV coefficients) pixel (col, row) instead casts the ray of the
undistorted normalised point that the lens model maps onto it, so the image is what a camera with
that lens sees (the benchmarks' raw, distorted images); obstacle rectangles are then found by
mapping their normalised bounding boxes through the lens model.
"""

from __future__ import annotations

import concurrent.futures
import math

import cv2
import numpy as np

from autoloop.data.synthetic.textures import MIP_LEVELS, TextureAtlas
from autoloop.data.synthetic.world import FaceTable, World
from autoloop.data.image_stream import distort_normalized, undistort_normalized
from autoloop.geometry.pose_rows import quaternion_to_matrix

__all__ = ["Renderer"]

_NEAR = 0.01  # near plane (m) used only to bound obstacles' screen rectangles
_BOX_EDGES = np.array([(0, 1), (2, 3), (4, 5), (6, 7), (0, 2), (1, 3), (4, 6), (5, 7),
                       (0, 4), (1, 5), (2, 6), (3, 7)])
_REMAP_COLS = 1024  # width of the (rows, cols) maps handed to cv2.remap
_BAND_ROWS = 80  # rows rendered per work item


def _as_map(values: np.ndarray, rows: int) -> np.ndarray:
    """``(n,)`` -> ``(rows, _REMAP_COLS)`` (zero padded): OpenCV maps need < 32767 rows and columns."""
    if values.shape[0] == rows * _REMAP_COLS:
        return values.reshape(rows, _REMAP_COLS)
    out = np.zeros(rows * _REMAP_COLS, dtype=values.dtype)
    out[: values.shape[0]] = values
    return out.reshape(rows, _REMAP_COLS)


class Renderer:
    """Renders one world with a fixed camera model.

    Args:
        world: the scene geometry.
        faces: its face table.
        atlas: the face textures.
        width, height: image size in pixels.
        intrinsics: ``(fx, fy, cx, cy)``.
        threads: horizontal bands rendered in parallel (NumPy and OpenCV release the GIL); the
            result does not depend on it.
        distortion: OpenCV lens coefficients ``[k1 k2 p1 p2 [k3 ...]]`` of the rendered image, or None
            (pinhole). The returned depth is then the z-depth along each pixel's (distorted) ray.
    """

    def __init__(self, world: World, faces: FaceTable, atlas: TextureAtlas, width: int, height: int,
                 intrinsics: tuple[float, float, float, float], threads: int = 2,
                 distortion: np.ndarray | None = None):
        self.world, self.faces, self.atlas = world, faces, atlas
        self.width, self.height = int(width), int(height)
        self.fx, self.fy, self.cx, self.cy = (float(v) for v in intrinsics)
        cols, rows = np.meshgrid(np.arange(width, dtype=np.float64), np.arange(height, dtype=np.float64))
        xn, yn = (cols - self.cx) / self.fx, (rows - self.cy) / self.fy
        self.distortion = None
        if distortion is not None and np.any(np.asarray(distortion) != 0):
            self.distortion = np.asarray(distortion, dtype=np.float64)
            xn, yn = undistort_normalized(xn, yn, self.distortion)
            margin = 0.02
            self._normalized_range = (xn.min() - margin, xn.max() + margin, yn.min() - margin, yn.max() + margin)
        self._rays = np.stack([xn, yn, np.ones_like(cols)])
        self._rays = self._rays.reshape(3, -1).astype(np.float32)  # (3, H*W), z = 1
        self._focal = math.sqrt(self.fx * self.fy)

        # obstacle bounding boxes (boxes first, then cylinders) and their 8 corners
        cyl = world.cylinders
        cyl_lo = np.stack([cyl[:, 0] - cyl[:, 2], cyl[:, 3], cyl[:, 1] - cyl[:, 2]], -1)
        cyl_hi = np.stack([cyl[:, 0] + cyl[:, 2], cyl[:, 4], cyl[:, 1] + cyl[:, 2]], -1)
        self._obj_lo = np.concatenate([world.boxes_lo, cyl_lo]).reshape(-1, 3)
        self._obj_hi = np.concatenate([world.boxes_hi, cyl_hi]).reshape(-1, 3)
        bits = np.array([[(k >> 2) & 1, (k >> 1) & 1, k & 1] for k in range(8)], dtype=bool)
        self._corners = np.where(bits[None], self._obj_hi[:, None], self._obj_lo[:, None])  # (P, 8, 3)

        # per-face parameters as contiguous columns (np.take on them is fast)
        self._face_axis = faces.geo_axis.astype(np.int8)
        self._geo_u_lo = faces.geo_u_lo.astype(np.float32)
        self._geo_v_lo = faces.geo_v_lo.astype(np.float32)
        self._tile_base = faces.tile_base.astype(np.intp)
        self._tiles_v = faces.tiles_v.astype(np.intp)
        self._last_u = (faces.tiles_u - 1).astype(np.float32)
        self._last_v = (faces.tiles_v - 1).astype(np.float32)
        self._tiled = bool((faces.tiles_u > 1).any() or (faces.tiles_v > 1).any())
        self._density = atlas.density.astype(np.float32)
        self._u_offset = (faces.u_lo * atlas.density).astype(np.float32)
        self._v_offset = (faces.v_lo * atlas.density).astype(np.float32)
        self._cylinders = [np.ascontiguousarray(world.cylinders[:, k], dtype=np.float32) for k in range(3)]
        self._mip_atlas = atlas.image
        # per (tile, level), flattened as tile * (MIP_LEVELS + 1) + level: where the tile's rectangle
        # starts in the mip atlas and the largest sample coordinate inside it
        scale = 1.0 / (1 << np.arange(MIP_LEVELS + 1))
        rect = atlas.rect.astype(np.float64)
        offsets = atlas.level_offsets.astype(np.float64)
        self._x_start = (rect[:, :1] * scale + offsets[:, 0]).astype(np.float32).reshape(-1)
        self._y_start = (rect[:, 1:2] * scale + offsets[:, 1]).astype(np.float32).reshape(-1)
        self._x_last = (rect[:, 2:3] * scale - 1.0).astype(np.float32).reshape(-1)
        self._y_last = (rect[:, 3:4] * scale - 1.0).astype(np.float32).reshape(-1)
        self._level_scale = scale.astype(np.float32)
        self.threads = max(1, int(threads))
        self._pool = None

    # ------------------------------------------------------------------ geometry

    def _screen_rects(self, rot: np.ndarray, origin: np.ndarray):
        """Pixel rectangles ``(P, 4)`` [x0, x1, y0, y1] and nearest depths ``(P,)`` of the obstacles."""
        if len(self._corners) == 0:
            return np.zeros((0, 4), dtype=np.int64), np.zeros(0)
        cam = np.einsum("pkj,ji->pki", self._corners - origin, rot)  # (P, 8, 3) camera coordinates
        a, b = cam[:, _BOX_EDGES[:, 0]], cam[:, _BOX_EDGES[:, 1]]
        za, zb = a[..., 2], b[..., 2]
        crosses = (za - _NEAR) * (zb - _NEAR) < 0
        with np.errstate(divide="ignore", invalid="ignore"):
            s = np.where(crosses, (_NEAR - za) / (zb - za), 0.0)
        clipped = a + s[..., None] * (b - a)
        points = np.concatenate([cam, clipped], axis=1)
        valid = np.concatenate([cam[..., 2] > _NEAR, crosses], axis=1)
        z = np.where(valid, np.maximum(points[..., 2], _NEAR), 1.0)
        u = self.fx * points[..., 0] / z + self.cx
        v = self.fy * points[..., 1] / z + self.cy
        big = 1e9
        umin = np.where(valid, u, big).min(1)
        umax = np.where(valid, u, -big).max(1)
        vmin = np.where(valid, v, big).min(1)
        vmax = np.where(valid, v, -big).max(1)
        zmin = np.where(valid, points[..., 2], np.inf).min(1)
        if self.distortion is not None:
            umin, umax, vmin, vmax = self._distorted_bounds(umin, umax, vmin, vmax)
        rects = np.stack([
            np.clip(np.floor(umin) - 1, 0, self.width), np.clip(np.ceil(umax) + 2, 0, self.width),
            np.clip(np.floor(vmin) - 1, 0, self.height), np.clip(np.ceil(vmax) + 2, 0, self.height),
        ], -1).astype(np.int64)
        rects[~valid.any(1)] = 0
        return rects, zmin

    def _distorted_bounds(self, umin, umax, vmin, vmax, samples: int = 33):
        """Pinhole pixel bounds -> bounds of the same normalised boxes seen through the lens.

        Each box is clipped to the normalised range the image's rays cover, its boundary sampled
        and mapped through the lens model; the lens maps the box's boundary onto the boundary of
        its image there, so the samples' bounds (plus the caller's margin) bound the region.
        """
        x_lo, x_hi, y_lo, y_hi = self._normalized_range
        x0 = np.clip((umin - self.cx) / self.fx, x_lo, x_hi)
        x1 = np.clip((umax - self.cx) / self.fx, x_lo, x_hi)
        y0 = np.clip((vmin - self.cy) / self.fy, y_lo, y_hi)
        y1 = np.clip((vmax - self.cy) / self.fy, y_lo, y_hi)
        empty = (x1 <= x0) | (y1 <= y0) | (umin > umax)
        s = np.linspace(0.0, 1.0, samples)[None]
        xs = np.concatenate([x0[:, None] + (x1 - x0)[:, None] * s, x0[:, None].repeat(samples, 1),
                             x1[:, None].repeat(samples, 1), x0[:, None] + (x1 - x0)[:, None] * s], 1)
        ys = np.concatenate([y0[:, None].repeat(samples, 1), y0[:, None] + (y1 - y0)[:, None] * s,
                             y0[:, None] + (y1 - y0)[:, None] * s, y1[:, None].repeat(samples, 1)], 1)
        xd, yd = distort_normalized(xs, ys, self.distortion)
        u, v = self.fx * xd + self.cx, self.fy * yd + self.cy
        big = 1e9
        umin_d, umax_d = u.min(1) - 1, u.max(1) + 1
        vmin_d, vmax_d = v.min(1) - 1, v.max(1) + 1
        umin_d[empty], umax_d[empty], vmin_d[empty], vmax_d[empty] = big, -big, big, -big
        return umin_d, umax_d, vmin_d, vmax_d

    def _intersect(self, d: np.ndarray, origin: np.ndarray, rects: np.ndarray, zmin: np.ndarray, row0: int):
        """Depth ``(h, W)`` float32 and face id ``(h, W)`` int32 of the band of rays ``d`` ``(3, h, W)``
        starting at image row ``row0``."""
        with np.errstate(divide="ignore"):
            inv = np.float32(1.0) / d  # +-inf where a component is exactly 0: the slab tests cope
        o = [float(v) for v in origin]
        lo, hi = self.world.lo, self.world.hi
        band_rows = d.shape[1]

        # 1. exit through the enclosure (the camera is inside, so exactly one of t_lo, t_hi is > 0)
        depth = face = None
        for a in range(3):
            t_lo = (float(lo[a]) - o[a]) * inv[a]
            t_hi = (float(hi[a]) - o[a]) * inv[a]
            through_hi = t_hi >= t_lo
            t_exit = np.maximum(t_lo, t_hi, out=t_lo)
            if depth is None:
                depth, face = t_exit, through_hi.astype(np.int32)
            else:
                closer = t_exit < depth
                np.putmask(depth, closer, t_exit)
                np.putmask(face, closer, np.where(through_hi, 2 * a + 1, 2 * a).astype(np.int32))

        # 2. obstacles, front to back
        nb = self.world.num_boxes
        axz = d[0] * d[0] + d[2] * d[2]
        for p in np.argsort(zmin, kind="stable"):
            x0, x1, y0, y1 = rects[p]
            y0, y1 = max(y0 - row0, 0), min(y1 - row0, band_rows)
            if x1 <= x0 or y1 <= y0:
                continue
            region = (slice(y0, y1), slice(x0, x1))
            cur = depth[region]
            if zmin[p] >= cur.max():
                continue  # everything there is already nearer than this obstacle can be
            if p < nb:
                t, hit_face = self._hit_box(p, o, inv, region)
            else:
                t, hit_face = self._hit_cylinder(p - nb, o, d, inv, axz, region)
            hit = t < cur
            np.putmask(cur, hit, t)
            if isinstance(hit_face, np.ndarray):
                np.putmask(face[region], hit, hit_face)
            else:
                face[region][hit] = hit_face
        return depth, face

    def _hit_box(self, b, o, inv, region):
        """Entry distance (inf where the ray misses) and entry face of the rays in ``region``."""
        t_near = t_far = None
        entry_face = None
        lo, hi = self.world.boxes_lo[b], self.world.boxes_hi[b]
        base = 6 + 6 * b
        for a in range(3):
            s_lo, s_hi = float(lo[a]) - o[a], float(hi[a]) - o[a]
            ia = inv[a][region]
            if s_lo > 0:  # camera before the slab: enters through the lo face
                enter, leave, fid = s_lo * ia, s_hi * ia, base + 2 * a
            elif s_hi < 0:  # camera after the slab: enters through the hi face
                enter, leave, fid = s_hi * ia, s_lo * ia, base + 2 * a + 1
            else:  # inside the slab: this axis only bounds the exit
                enter, leave, fid = None, np.maximum(s_lo * ia, s_hi * ia), None
            if enter is not None:
                if t_near is None:
                    t_near, entry_face = enter, fid
                else:
                    later = enter > t_near
                    if not isinstance(entry_face, np.ndarray):
                        entry_face = np.full(enter.shape, entry_face, dtype=np.int32)
                    np.putmask(entry_face, later, fid)
                    np.maximum(t_near, enter, out=t_near)
            t_far = leave if t_far is None else np.minimum(t_far, leave, out=t_far)
        if t_near is None:  # camera inside the box: cannot happen with the clearance kept
            return np.full(t_far.shape, np.inf, dtype=np.float32), base
        miss = (t_near >= t_far) | (t_near <= 0)
        t_near[miss] = np.inf
        return t_near, entry_face

    def _hit_cylinder(self, c, o, d, inv, axz, region):
        """Distance and face id of the rays in ``region`` hitting cylinder ``c`` (side or top cap)."""
        cx, cz, r, y_top, y_bottom = (float(v) for v in self.world.cylinders[c])
        base = 6 + 6 * self.world.num_boxes + 2 * c
        ex, ez = o[0] - cx, o[2] - cz
        dx, dy, dz = d[0][region], d[1][region], d[2][region]
        a = np.maximum(axz[region], np.float32(1e-12))
        half_b = ex * dx + ez * dz
        disc = half_b * half_b - a * (ex * ex + ez * ez - r * r)
        with np.errstate(invalid="ignore"):
            t = (-half_b - np.sqrt(np.maximum(disc, np.float32(0.0)))) / a
        y = o[1] + t * dy
        side = (disc > 0) & (t > 0) & (y >= y_top) & (y <= y_bottom)
        t[~side] = np.inf
        hit_face = np.full(t.shape, base, dtype=np.int32)
        if o[1] < y_top:  # camera above the top cap
            t_cap = (y_top - o[1]) * inv[1][region]
            px, pz = ex + t_cap * dx, ez + t_cap * dz
            cap = (t_cap > 0) & (px * px + pz * pz <= r * r) & (t_cap < t)
            np.putmask(t, cap, t_cap)
            hit_face[cap] = base + 1
        return t, hit_face

    # ------------------------------------------------------------------ shading

    def _shade(self, depth, face, d, origin):
        """Colour ``(H, W, 3)`` uint8 of the hits (see the module docstring)."""
        t = depth.reshape(-1)
        face = face.reshape(-1).astype(np.intp)  # np.take converts other index types on every call
        d = d.reshape(3, -1)
        o = [float(v) for v in origin]
        axis = np.take(self._face_axis, face)
        px, py, pz = d[0] * t + o[0], d[1] * t + o[1], d[2] * t + o[2]
        on_x, on_y = axis == 0, axis == 1
        u = np.where(on_x, pz, px)
        v = np.where(on_y, pz, py)
        cos_term = np.abs(np.where(on_x, d[0], np.where(on_y, d[1], d[2])))
        if self.world.num_cylinders:
            cyl = np.flatnonzero(axis < 0)
            if cyl.size:
                c = (face[cyl] - 6 - 6 * self.world.num_boxes) // 2
                cx, cz, r = (self._cylinders[k][c] for k in range(3))
                rx, rz = px[cyl] - cx, pz[cyl] - cz
                u[cyl] = (np.arctan2(rz, rx) + np.float32(math.pi)) * r
                cos_term[cyl] = np.abs(d[0, cyl] * rx + d[2, cyl] * rz) / r
        if self._tiled:  # geometric face -> the tile holding (u, v)
            # (u - u_lo) >= 0 up to rounding, and the cast truncates tiny negatives to 0
            inv_tile = np.float32(1.0 / self.faces.tile_size)
            iu = np.minimum((u - np.take(self._geo_u_lo, face)) * inv_tile, np.take(self._last_u, face))
            iv = np.minimum((v - np.take(self._geo_v_lo, face)) * inv_tile, np.take(self._last_v, face))
            face = np.take(self._tile_base, face) + iu.astype(np.intp) * np.take(self._tiles_v, face) + iv.astype(np.intp)
        else:
            face = np.take(self._tile_base, face)
        density = np.take(self._density, face)
        x_tex = u * density - np.take(self._u_offset, face)
        y_tex = v * density - np.take(self._v_offset, face)
        footprint = density * t / (np.float32(self._focal) * np.sqrt(np.maximum(cos_term, np.float32(0.02))))
        level = np.minimum(np.log2(np.maximum(footprint, np.float32(1.0))), np.float32(MIP_LEVELS))
        lower = level.astype(np.intp)
        frac = level - np.floor(level)
        upper = np.minimum(lower + 1, MIP_LEVELS)
        rows = -(-t.shape[0] // _REMAP_COLS)
        tile_level = face * (MIP_LEVELS + 1)
        fine = self._sample(lower, tile_level + lower, x_tex, y_tex, rows)
        coarse = self._sample(upper, tile_level + upper, x_tex, y_tex, rows)
        weight = _as_map(frac, rows)
        colour = cv2.blendLinear(fine, coarse, np.float32(1.0) - weight, weight)
        return colour.reshape(-1, 3)[: t.shape[0]].reshape(*depth.shape, 3)

    def _sample(self, level, tile_level, x_tex, y_tex, rows):
        """Bilinear samples ``(rows, _REMAP_COLS, 3)`` uint8 of the mip atlas at per-pixel ``level``.

        ``x_tex, y_tex`` are level-0 texel coordinates (texel edges at integers) inside the tile;
        at level L the sample point is ``x / 2^L - 0.5``, kept inside the tile's rectangle so that
        bilinear taps never read a neighbouring tile.
        """
        scale = np.take(self._level_scale, level)
        half = np.float32(0.5)
        x = np.minimum(np.maximum(x_tex * scale - half, 0), np.take(self._x_last, tile_level))
        y = np.minimum(np.maximum(y_tex * scale - half, 0), np.take(self._y_last, tile_level))
        x += np.take(self._x_start, tile_level)
        y += np.take(self._y_start, tile_level)
        return cv2.remap(self._mip_atlas, _as_map(x, rows), _as_map(y, rows), cv2.INTER_LINEAR,
                         borderMode=cv2.BORDER_REPLICATE)

    # ------------------------------------------------------------------ public

    def render(self, camera_to_world: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Render one frame.

        Args:
            camera_to_world: ``(7,)`` pose ``[tx, ty, tz, qx, qy, qz, qw]`` in world axes.

        Returns:
            ``(H, W, 3)`` uint8 BGR image and ``(H, W)`` float32 z-depth in metres.
        """
        pose = np.asarray(camera_to_world, dtype=np.float64)
        rot = quaternion_to_matrix(pose[3:])
        origin = pose[:3]
        # einsum, not matmul: a (3, 3) x (3, H*W) BLAS call is slower here and may spin BLAS threads
        d = np.einsum("ij,jn->in", rot.astype(np.float32), self._rays).reshape(3, self.height, self.width)
        rects, zmin = self._screen_rects(rot, origin)
        # bands of about _BAND_ROWS rows: their temporaries stay small (cache-resident and reused by
        # malloc instead of fresh pages), and two threads render bands concurrently
        bands = max(self.threads, -(-self.height // _BAND_ROWS))
        bounds = np.linspace(0, self.height, bands + 1).round().astype(int)

        def band(k):
            r0, r1 = int(bounds[k]), int(bounds[k + 1])
            rays = np.ascontiguousarray(d[:, r0:r1])
            depth, face = self._intersect(rays, origin, rects, zmin, r0)
            return self._shade(depth, face, rays, origin), depth

        if self.threads == 1:
            parts = [band(k) for k in range(bands)]
        else:
            if self._pool is None:
                self._pool = concurrent.futures.ThreadPoolExecutor(self.threads, thread_name_prefix="render")
            parts = list(self._pool.map(band, range(bands)))
        image = np.concatenate([p[0] for p in parts]) if len(parts) > 1 else parts[0][0]
        depth = np.concatenate([p[1] for p in parts]) if len(parts) > 1 else parts[0][1]
        if not np.all(np.isfinite(depth)) or depth.min() <= 0:
            raise RuntimeError(f"a ray left the world at pose {pose.tolist()} (camera outside the enclosure?)")
        return image, depth

    def close(self) -> None:
        """Stop the worker threads (also done when the renderer is garbage collected)."""
        if self._pool is not None:
            self._pool.shutdown()
            self._pool = None

    def __del__(self):
        pool = getattr(self, "_pool", None)
        if pool is not None:
            pool.shutdown(wait=False)
