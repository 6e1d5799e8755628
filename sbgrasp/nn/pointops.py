"""Point-cloud operators in plain torch (CPU and CUDA, no compiled extension).

All operators are batched: clouds are ``(B, N, 3)`` float tensors, feature maps are
``(B, C, N)`` (channels first, as the Conv1d layers want them), index tensors are int64.
Pairwise work is done in chunks of query rows so that no temporary exceeds about
``CHUNK_ELEMS`` elements per batch item, which bounds memory on CPU.

Semantics follow the PointNet++ / GraspNet CUDA kernels the paper's code uses:

- ``furthest_point_sample`` starts at index 0; ties go to the lowest index; asking for more
  points than the cloud holds repeats index 0 once every point is taken.
- ``ball_query`` / ``cylinder_query`` return the *first* ``nsample`` hits in point-index
  order; when fewer are found the row is padded by repeating the first hit. A ball query
  with no hit returns index 0 (as the CUDA kernel does); a cylinder query with no hit
  returns the point nearest to the centre (the CUDA kernel returns 0, an arbitrary point).
- ``knn`` returns neighbours sorted by distance; when the reference cloud has fewer than
  ``k`` points the row is padded by repeating the nearest one.
- ``three_interpolate`` uses inverse Euclidean distance weights ``1 / (d + 1e-8)``.

Distances use ``torch.cdist`` on coordinates re-centred on the reference cloud's mean, so
the float32 matrix-product form does not blur millimetre-scale neighbourhoods of points a
metre from the camera (see ``pairwise_distance``). Boolean reductions run through numpy on
CPU, where they are several times faster than torch's.
"""

from __future__ import annotations

from typing import Sequence

import numpy as np
import torch

CHUNK_ELEMS = 1 << 22  # pairwise elements per chunk and batch item (~4M)
_FORCE_TORCH_SELECT = False  # tests set this to run the torch (CUDA) code paths on CPU

__all__ = [
    "CHUNK_ELEMS",
    "furthest_point_sample",
    "gather_points",
    "gather_features",
    "first_k_true",
    "ball_query",
    "knn",
    "cylinder_query",
    "multi_cylinder_query",
    "three_nn",
    "three_interpolate",
    "interpolate_features",
    "pairwise_distance",
]


def _chunk_rows(n_cols: int, batch: int = 1) -> int:
    return max(1, CHUNK_ELEMS // max(1, n_cols * max(1, batch)))


def pairwise_distance(a: torch.Tensor, b: torch.Tensor) -> torch.Tensor:
    """Euclidean distances ``(B, S, N)`` between ``a (B, S, 3)`` and ``b (B, N, 3)``.

    Both clouds are first shifted by the mean of ``b`` so that the fast matrix-product form
    of ``torch.cdist`` works on small coordinates (a scene ~0.3 m across: squared-distance
    error ~1e-8 m^2, i.e. micrometres at centimetre range).
    """
    m = b.mean(dim=1, keepdim=True)
    return torch.cdist(a - m, b - m)


def _flat_nonzero(mask: torch.Tensor) -> torch.Tensor:
    """Flat (row-major) indices of the True entries; numpy on CPU (several times faster there)."""
    if mask.device.type == "cpu" and not _FORCE_TORCH_SELECT:
        return torch.from_numpy(np.flatnonzero(mask.contiguous().numpy()))
    return mask.reshape(-1).nonzero().squeeze(-1)


# ----------------------------------------------------------------------------- sampling


@torch.no_grad()
def furthest_point_sample(xyz: torch.Tensor, npoint: int) -> torch.Tensor:
    """Farthest-point sampling: indices ``(B, npoint)`` into ``xyz (B, N, 3)``.

    Greedy: start at index 0, then repeatedly take the point farthest (squared Euclidean)
    from the chosen set; ties go to the lowest index. CPU tensors take a numpy loop (lower
    per-step overhead), other devices the torch loop; both give the same indices.
    """
    if xyz.dim() != 3 or xyz.shape[-1] != 3:
        raise ValueError(f"xyz must be (B, N, 3), got {tuple(xyz.shape)}")
    B, N, _ = xyz.shape
    if N == 0 or npoint == 0:
        return torch.zeros(B, npoint, dtype=torch.long, device=xyz.device)
    if xyz.device.type == "cpu":
        return _fps_numpy(xyz, npoint)
    return _fps_torch(xyz, npoint)


def _fps_torch(xyz: torch.Tensor, npoint: int) -> torch.Tensor:
    B, N, _ = xyz.shape
    dev = xyz.device
    pt = xyz.float().transpose(1, 2).contiguous()  # (B, 3, N)
    out = torch.zeros(B, npoint, dtype=torch.long, device=dev)
    dist = torch.full((B, N), float("inf"), device=dev)
    far = torch.zeros(B, dtype=torch.long, device=dev)
    ar = torch.arange(B, device=dev)
    tmp = torch.empty(B, 3, N, device=dev)
    d = torch.empty(B, N, device=dev)
    for i in range(npoint):
        out[:, i] = far
        torch.sub(pt, pt[ar, :, far].unsqueeze(-1), out=tmp)
        tmp.square_()
        torch.sum(tmp, 1, out=d)
        torch.minimum(dist, d, out=dist)
        far = torch.argmax(dist, dim=-1)
    return out


def _fps_numpy(xyz: torch.Tensor, npoint: int) -> torch.Tensor:
    pts = xyz.detach().float().numpy()
    B, N, _ = pts.shape
    out = np.zeros((B, npoint), dtype=np.int64)
    for b in range(B):
        px, py, pz = (np.ascontiguousarray(pts[b, :, j]) for j in range(3))
        dist = np.full(N, np.inf, dtype=np.float32)
        d = np.empty(N, dtype=np.float32)
        t = np.empty(N, dtype=np.float32)
        far = 0
        ob = out[b]
        for i in range(npoint):
            ob[i] = far
            np.subtract(px, px[far], out=d)
            np.square(d, out=d)
            np.subtract(py, py[far], out=t)
            np.square(t, out=t)
            d += t
            np.subtract(pz, pz[far], out=t)
            np.square(t, out=t)
            d += t
            np.minimum(dist, d, out=dist)
            far = int(dist.argmax())
    return torch.from_numpy(out)


# ----------------------------------------------------------------------------- gathers


def gather_points(x: torch.Tensor, idx: torch.Tensor) -> torch.Tensor:
    """``x (B, N, C)`` gathered at ``idx (B, *S)`` -> ``(B, *S, C)`` (differentiable in ``x``)."""
    B, N, C = x.shape
    flat = idx.reshape(B, -1)
    out = torch.gather(x, 1, flat.unsqueeze(-1).expand(B, flat.shape[1], C))
    return out.reshape(*idx.shape, C)


def gather_features(feats: torch.Tensor, idx: torch.Tensor) -> torch.Tensor:
    """``feats (B, C, N)`` gathered at ``idx (B, *S)`` -> ``(B, C, *S)`` (differentiable)."""
    B, C, N = feats.shape
    flat = idx.reshape(B, 1, -1).expand(B, C, -1)
    out = torch.gather(feats, 2, flat)
    return out.reshape(B, C, *idx.shape[1:])


def first_k_true(mask: torch.Tensor, k: int) -> tuple[torch.Tensor, torch.Tensor]:
    """Positions of the first ``k`` True entries along the last axis.

    ``mask (..., N)`` bool -> ``idx (..., k)`` int64 and ``count (...)`` = min(#True, k).
    Rows with fewer than ``k`` hits are padded by repeating their first hit; rows with no
    hit are all 0 (the caller decides what an empty row means). Uses a flat ``nonzero``
    (row-major order = index order) and a per-row rank: one pass plus the hits.
    """
    *lead, N = mask.shape
    dev = mask.device
    m2 = mask.reshape(-1, N)
    R = m2.shape[0]
    if k <= 0 or N == 0 or R == 0:
        return (torch.zeros(*lead, max(k, 0), dtype=torch.long, device=dev),
                torch.zeros(lead, dtype=torch.long, device=dev))
    flat = _flat_nonzero(m2).to(dev)
    rows = torch.div(flat, N, rounding_mode="floor")
    cols = flat - rows * N
    counts = torch.bincount(rows, minlength=R)
    starts = torch.cumsum(counts, 0) - counts
    rank = torch.arange(rows.shape[0], device=dev) - starts[rows]
    slot = torch.where(rank < k, rows * k + rank, torch.full_like(rank, R * k))
    flatbuf = torch.zeros(R * k + 1, dtype=torch.long, device=dev)
    flatbuf.index_put_((slot,), cols)  # only the dump slot R*k gets repeated writes
    buf = flatbuf[: R * k].view(R, k)
    count = counts.clamp(max=k)
    pos = torch.arange(k, device=dev)
    buf = torch.where(pos < count.unsqueeze(-1), buf, buf[:, :1])
    return buf.reshape(*lead, k), count.reshape(lead)


# ----------------------------------------------------------------------------- queries


@torch.no_grad()
def ball_query(xyz: torch.Tensor, new_xyz: torch.Tensor, radius: float, nsample: int) -> torch.Tensor:
    """Indices ``(B, S, nsample)`` of points of ``xyz (B, N, 3)`` within ``radius`` of ``new_xyz (B, S, 3)``.

    A point is inside when ``|p - c| < radius``. First ``nsample`` hits in index order,
    padded with the first hit; a row with no hit is all 0.
    """
    B, N, _ = xyz.shape
    S = new_xyz.shape[1]
    out = torch.empty(B, S, nsample, dtype=torch.long, device=xyz.device)
    step = _chunk_rows(N, B)
    for s0 in range(0, S, step):
        d = pairwise_distance(new_xyz[:, s0:s0 + step].float(), xyz.float())
        out[:, s0:s0 + step] = first_k_true(d < radius, nsample)[0]
    return out


@torch.no_grad()
def knn(query: torch.Tensor, ref: torch.Tensor, k: int) -> tuple[torch.Tensor, torch.Tensor]:
    """k nearest neighbours of ``query (B, S, 3)`` in ``ref (B, N, 3)``.

    Returns ``dist (B, S, k)`` (Euclidean, ascending) and ``idx (B, S, k)``. When ``N < k``
    the rows are padded by repeating the nearest neighbour.
    """
    B, S, _ = query.shape
    N = ref.shape[1]
    if N == 0:
        raise ValueError("knn: reference cloud is empty")
    kk = min(k, N)
    dists = torch.empty(B, S, kk, device=query.device)
    idxs = torch.empty(B, S, kk, dtype=torch.long, device=query.device)
    step = _chunk_rows(N, B)
    for s0 in range(0, S, step):
        d = pairwise_distance(query[:, s0:s0 + step].float(), ref.float())
        v, i = torch.topk(d, kk, dim=-1, largest=False, sorted=True)
        dists[:, s0:s0 + step] = v
        idxs[:, s0:s0 + step] = i
    if kk < k:
        pad = k - kk
        dists = torch.cat([dists, dists[..., :1].expand(B, S, pad)], dim=-1)
        idxs = torch.cat([idxs, idxs[..., :1].expand(B, S, pad)], dim=-1)
    return dists, idxs


def _as_list(x) -> list[float]:
    if isinstance(x, (int, float)):
        return [float(x)]
    return [float(v) for v in x]


@torch.no_grad()
def multi_cylinder_query(
    xyz: torch.Tensor,
    centers: torch.Tensor,
    rot: torch.Tensor,
    radii: Sequence[float],
    hmin: float,
    hmaxs: Sequence[float],
    nsample: int,
    return_local: bool = False,
):
    """Points inside gripper-frame cylinders, for several radii and heights at once.

    ``xyz (B, N, 3)`` cloud, ``centers (B, S, 3)`` grasp points, ``rot (B, S, 3, 3)``
    gripper rotations (columns = gripper x / y / z axes in the cloud frame). A point ``p``
    has gripper-frame coordinates ``q = R^T (p - c)`` and lies in cylinder (r, h) when
    ``q_y^2 + q_z^2 < r^2`` and ``hmin < q_x < h``.

    Returns ``idx (B, S, R, H, nsample)`` (R = len(radii), H = len(hmaxs)); with
    ``return_local`` also ``local (B, S, R, H, nsample, 3)``, the gathered points centred
    and rotated into the gripper frame (not scaled). Per cylinder: first ``nsample`` hits in
    index order, padded with the first hit; an empty cylinder gets the point nearest ``c``.
    All cylinders share one transform; points are first filtered by the largest cylinder.
    """
    radii = _as_list(radii)
    hmaxs = _as_list(hmaxs)
    B, N, _ = xyz.shape
    S = centers.shape[1]
    R, H = len(radii), len(hmaxs)
    dev = xyz.device
    idx_out = torch.empty(B, S, R, H, nsample, dtype=torch.long, device=dev)
    loc_out = torch.empty(B, S, R, H, nsample, 3, device=dev) if return_local else None
    rmax2 = max(radii) ** 2
    hmax_all = max(hmaxs)
    pts = xyz.float()
    step = _chunk_rows(N)
    for b in range(B):
        pT = pts[b].T.contiguous()  # (3, N)
        for s0 in range(0, S, step):
            c = centers[b, s0:s0 + step].float()  # (s, 3)
            axes = rot[b, s0:s0 + step].float().transpose(1, 2)  # (s, 3, 3), rows = gripper axes
            s_n = c.shape[0]
            off = torch.einsum("sij,sj->si", axes, c)  # (s, 3)
            # gripper-frame coordinates, one GEMM per axis: (s, 3) @ (3, N)
            lx = torch.addmm(-off[:, 0:1], axes[:, 0], pT)
            ly = torch.addmm(-off[:, 1:2], axes[:, 1], pT)
            lz = torch.addmm(-off[:, 2:3], axes[:, 2], pT)
            d2 = ly * ly + lz * lz
            outer = (d2 < rmax2) & (lx > hmin) & (lx < hmax_all)
            # sparse candidate list in (row, point index) order = index order within a row
            nz = _flat_nonzero(outer).to(dev)  # flat (row * N + col), row-major
            cx, cd2 = lx.view(-1)[nz], d2.view(-1)[nz]
            if dev.type == "cpu" and not _FORCE_TORCH_SELECT:
                fin, cnt = _cylinder_select_numpy(nz, cx, cd2, N, s_n, radii, hmin, hmaxs, nsample)
            else:
                fin, cnt = _cylinder_select_torch(nz, cx, cd2, N, s_n, radii, hmin, hmaxs, nsample)
            empty = cnt == 0  # (RH, s)
            if bool(empty.any()):
                er = torch.nonzero(empty.any(0)).squeeze(-1)
                nearest = torch.argmin(lx[er] ** 2 + d2[er], dim=-1)  # |p - c|^2
                sub = fin[:, er]
                fin[:, er] = torch.where(empty[:, er].unsqueeze(-1), nearest.view(1, -1, 1), sub)
            fin = fin.view(R, H, s_n, nsample).permute(2, 0, 1, 3).contiguous()
            idx_out[b, s0:s0 + step] = fin
            if return_local:
                flat = fin.reshape(s_n, -1)
                loc = torch.stack([torch.gather(lx, 1, flat), torch.gather(ly, 1, flat),
                                   torch.gather(lz, 1, flat)], dim=-1)
                loc_out[b, s0:s0 + step] = loc.view(s_n, R, H, nsample, 3)
    if return_local:
        return idx_out, loc_out
    return idx_out


def _cylinder_select_numpy(nz, cx, cd2, N, s_n, radii, hmin, hmaxs, nsample):
    """First ``nsample`` hits per (row, radius, height) from the sparse candidate list (numpy).

    ``nz`` flat candidate indices (row * N + col, ascending), ``cx`` / ``cd2`` their gripper x
    and y^2 + z^2. Returns ``fin (RH, s, ns)`` point indices (padded with the first hit) and
    ``cnt (RH, s)`` hit counts (capped at ns).
    """
    R, H = len(radii), len(hmaxs)
    nz, cx, cd2 = nz.numpy(), cx.numpy(), cd2.numpy()
    rows = nz // N
    cols = nz - rows * N
    row_count = np.bincount(rows, minlength=s_n)
    row_end = np.cumsum(row_count)
    row_start = row_end - row_count
    fin = np.empty((R * H, s_n, nsample), dtype=np.int64)
    cnt = np.empty((R * H, s_n), dtype=np.int64)
    pos = np.arange(nsample)
    slot_base = rows * nsample
    above = cx > hmin
    cs0 = np.zeros(len(nz) + 1, dtype=np.int64)
    for ri, r in enumerate(radii):
        inr = (cd2 < r * r) & above
        for hi, h in enumerate(hmaxs):
            k = ri * H + hi
            inside = inr & (cx < h)
            np.cumsum(inside, out=cs0[1:])  # cs0[i] = hits before candidate i
            base = cs0[row_start]
            c = np.minimum(cs0[row_end] - base, nsample)
            rank = cs0[:-1] - base[rows]
            sel = np.flatnonzero(inside & (rank < nsample))
            buf = np.zeros(s_n * nsample, dtype=np.int64)
            buf[slot_base[sel] + rank[sel]] = cols[sel]
            buf = buf.reshape(s_n, nsample)
            fin[k] = np.where(pos < c[:, None], buf, buf[:, :1])
            cnt[k] = c
    return torch.from_numpy(fin), torch.from_numpy(cnt)


def _cylinder_select_torch(nz, cx, cd2, N, s_n, radii, hmin, hmaxs, nsample):
    """Torch twin of ``_cylinder_select_numpy`` (all R x H cylinders vectorised; for CUDA)."""
    R, H = len(radii), len(hmaxs)
    dev = nz.device
    rows = torch.div(nz, N, rounding_mode="floor")
    cols = nz - rows * N
    row_count = torch.bincount(rows, minlength=s_n)
    row_end = torch.cumsum(row_count, 0)
    row_start = row_end - row_count
    r2 = torch.tensor([r * r for r in radii], device=dev).view(R, 1, 1)
    hm = torch.tensor(hmaxs, device=dev).view(1, H, 1)
    inside = (cd2.view(1, 1, -1) < r2) & (cx.view(1, 1, -1) < hm) & (cx > hmin).view(1, 1, -1)
    inside = inside.reshape(R * H, -1)
    cs0 = torch.nn.functional.pad(torch.cumsum(inside, 1), (1, 0))  # hits before each candidate
    base = cs0[:, row_start]  # (RH, s)
    cnt = (cs0[:, row_end] - base).clamp(max=nsample)
    rank = cs0[:, :-1] - torch.gather(base, 1, rows.expand(R * H, -1))
    rh = torch.arange(R * H, device=dev).view(-1, 1)
    dump = R * H * s_n * nsample
    slot = torch.where(inside & (rank < nsample), (rh * s_n + rows) * nsample + rank, torch.full_like(rank, dump))
    buf = torch.zeros(dump + 1, dtype=torch.long, device=dev)
    buf.index_put_((slot.view(-1),), cols.expand(R * H, -1).reshape(-1))  # dump slot: repeated writes
    buf = buf[:dump].view(R * H, s_n, nsample)
    pos = torch.arange(nsample, device=dev)
    return torch.where(pos < cnt.unsqueeze(-1), buf, buf[..., :1]), cnt


@torch.no_grad()
def cylinder_query(
    xyz: torch.Tensor,
    centers: torch.Tensor,
    rot: torch.Tensor,
    radius: float,
    hmin: float,
    hmax: float,
    nsample: int,
) -> torch.Tensor:
    """One cylinder per centre: indices ``(B, S, nsample)`` (see ``multi_cylinder_query``)."""
    return multi_cylinder_query(xyz, centers, rot, [radius], hmin, [hmax], nsample)[:, :, 0, 0]


# ----------------------------------------------------------------------------- interpolation


@torch.no_grad()
def three_nn(unknown: torch.Tensor, known: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """Three nearest ``known (B, M, 3)`` points of each ``unknown (B, N, 3)``: ``dist, idx (B, N, 3)``."""
    return knn(unknown, known, 3)


def three_interpolate(feats: torch.Tensor, idx: torch.Tensor, weight: torch.Tensor) -> torch.Tensor:
    """Weighted sum of ``feats (B, C, M)`` at ``idx (B, N, 3)`` with ``weight (B, N, 3)`` -> ``(B, C, N)``."""
    g = gather_features(feats, idx)  # (B, C, N, 3)
    return (g * weight.unsqueeze(1)).sum(-1)


def interpolate_features(unknown: torch.Tensor, known: torch.Tensor, known_feats: torch.Tensor) -> torch.Tensor:
    """3-NN inverse-distance interpolation of ``known_feats (B, C, M)`` onto ``unknown (B, N, 3)``.

    Weights ``1 / (d + 1e-8)`` normalised to sum 1 (PointNet++ feature propagation).
    Differentiable in ``known_feats``. Returns ``(B, C, N)``.
    """
    dist, idx = three_nn(unknown, known)
    w = 1.0 / (dist + 1e-8)
    w = w / w.sum(-1, keepdim=True)
    return three_interpolate(known_feats, idx, w.to(known_feats.dtype))
