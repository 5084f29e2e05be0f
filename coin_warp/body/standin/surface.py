"""A closed mesh of exactly SMPL's size from the body's distance field.

1. Warp's marching cubes (on the CPU) at a grid spacing chosen so the welded surface has
   just under the target vertex count; keep the largest component; check genus 0.
2. Split the longest edges (an independent set per pass, new vertices projected onto the
   field) until the count is exact.  Each split of a closed genus-0 mesh adds one vertex and
   two faces, so F = 2 V - 4 holds throughout: 6890 vertices give 13776 triangles.
3. Tangential Laplacian relaxation with projection back onto the surface, and edge flips
   towards valence 6, even the triangles.

Vertices and faces are put in a canonical order (sorted) right after extraction and again at
the end, so nothing depends on the extractor's internal order.
"""

from __future__ import annotations

import logging

import numpy as np
import scipy.sparse as sp
from scipy.sparse.csgraph import connected_components

from coin_warp.body.standin.shape import BodySDF

log = logging.getLogger(__name__)

# The box the rest body fits in [m] (T-pose arm span about 1.74 m, height 1.70 m).
BOUNDS_LOWER = np.array([-0.92, -0.04, -0.18])
BOUNDS_UPPER = np.array([0.92, 1.75, 0.23])


def marching_cubes(sdf: BodySDF, spacing: float) -> tuple[np.ndarray, np.ndarray]:
    """The zero level set of ``sdf`` on a grid of ``spacing`` [m]: (V, 3) float64, (F, 3) int64.

    Faces wind counter-clockwise seen from outside (normals point out of the body).
    """
    import warp as wp
    import warp.geometry  # noqa: F401  (IsoSurfaceMarchingCubes lives here)

    from coin_warp.warp_runtime import init_warp

    init_warp()
    # Offset the grid by a fraction of a cell, so no node sits on the sole plane y = 0.
    lower = BOUNDS_LOWER - 0.381966 * spacing
    counts = np.ceil((BOUNDS_UPPER - lower) / spacing).astype(int) + 1
    axes = [lower[i] + spacing * np.arange(counts[i]) for i in range(3)]
    upper = np.array([axes[i][-1] for i in range(3)])
    grid = np.stack(np.meshgrid(*axes, indexing="ij"), axis=-1).reshape(-1, 3)
    field = sdf(grid).reshape(tuple(counts))
    # A node exactly on the surface would give coincident vertices; nudge it outside.
    field[field == 0.0] = 1e-9
    field_wp = wp.array(field.astype(np.float32), dtype=wp.float32, device="cpu")
    verts, indices = wp.geometry.IsoSurfaceMarchingCubes.extract(
        field_wp, 0.0, lower=tuple(map(float, lower)), upper=tuple(map(float, upper))
    )
    # Warp's triangles already wind counter-clockwise seen from the positive side (outside).
    return verts.numpy().astype(np.float64), indices.numpy().astype(np.int64).reshape(-1, 3)


def largest_component(verts: np.ndarray, faces: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The connected piece with the most faces, its vertices renumbered."""
    V = len(verts)
    rows = np.repeat(faces[:, 0], 2)
    cols = faces[:, 1:].reshape(-1)
    graph = sp.coo_matrix((np.ones(len(rows)), (rows, cols)), shape=(V, V))
    _, labels = connected_components(graph, directed=False)
    face_label = labels[faces[:, 0]]
    biggest = np.bincount(face_label).argmax()
    faces = faces[face_label == biggest]
    used = np.unique(faces)
    remap = np.full(V, -1, dtype=np.int64)
    remap[used] = np.arange(len(used))
    return verts[used], remap[faces]


def canonical_order(verts: np.ndarray, faces: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Sort vertices (top to bottom, then x, then z) and faces; windings are kept."""
    order = np.lexsort((verts[:, 2], verts[:, 0], -verts[:, 1]))
    rank = np.empty_like(order)
    rank[order] = np.arange(len(order))
    faces = rank[faces]
    # Rotate each face so its smallest index comes first (a rotation keeps the winding).
    shift = np.argmin(faces, axis=1)
    idx = (shift[:, None] + np.arange(3)[None]) % 3
    faces = np.take_along_axis(faces, idx, axis=1)
    faces = faces[np.lexsort((faces[:, 2], faces[:, 1], faces[:, 0]))]
    return verts[order], faces


def edge_faces(faces: np.ndarray, num_vertices: int) -> tuple[np.ndarray, np.ndarray]:
    """Undirected edges (E, 2) and, per edge, its two half-edges (E, 2) as 3 * face + corner.

    Raises RuntimeError unless every edge has exactly two faces (a closed manifold).
    """
    a = faces.reshape(-1)
    b = faces[:, [1, 2, 0]].reshape(-1)
    key = np.minimum(a, b) * num_vertices + np.maximum(a, b)
    order = np.argsort(key, kind="stable")
    sorted_key = key[order]
    if (
        len(order) % 2
        or not np.all(sorted_key[0::2] == sorted_key[1::2])
        or (len(order) > 2 and np.any(sorted_key[2::2] == sorted_key[1:-1:2]))
    ):
        raise RuntimeError("stand-in body surface is not a closed 2-manifold")
    halves = order.reshape(-1, 2)
    edges = np.stack([np.minimum(a, b), np.maximum(a, b)], axis=1)[halves[:, 0]]
    return edges, halves


def split_longest_edges(
    sdf: BodySDF, verts: np.ndarray, faces: np.ndarray, target_vertices: int
) -> tuple[np.ndarray, np.ndarray]:
    """Split edges, longest first, until the mesh has ``target_vertices`` vertices."""
    while len(verts) < target_vertices:
        edges, halves = edge_faces(faces, len(verts))
        length = np.linalg.norm(verts[edges[:, 0]] - verts[edges[:, 1]], axis=1)
        order = np.lexsort((edges[:, 1], edges[:, 0], -length))  # longest first, ties by index
        need = target_vertices - len(verts)
        taken = np.zeros(len(faces), dtype=bool)
        chosen = []
        for e in order:  # greedy independent set: no two chosen edges share a face
            f1, f2 = halves[e] // 3
            if not (taken[f1] or taken[f2]):
                taken[f1] = taken[f2] = True
                chosen.append(e)
                if len(chosen) == need:
                    break
        chosen = np.array(chosen)
        mids = sdf.project(0.5 * (verts[edges[chosen, 0]] + verts[edges[chosen, 1]]))
        new_ids = len(verts) + np.arange(len(chosen))
        new_faces = []
        faces = faces.copy()
        for side in range(2):
            h = halves[chosen, side]
            f, c = h // 3, h % 3
            p = faces[f, c]  # the half-edge runs p -> q; r is the corner opposite
            q = faces[f, (c + 1) % 3]
            r = faces[f, (c + 2) % 3]
            faces[f] = np.stack([p, new_ids, r], axis=1)
            new_faces.append(np.stack([new_ids, q, r], axis=1))
        faces = np.concatenate([faces] + new_faces)
        verts = np.concatenate([verts, mids])
    return verts, faces


def _min_angle(p: np.ndarray, q: np.ndarray, r: np.ndarray) -> np.ndarray:
    """Smallest corner angle [rad] of triangles (p, q, r), each (N, 3)."""

    def corner(o, u, w):
        a, b = u - o, w - o
        cos = np.sum(a * b, axis=1) / np.maximum(np.linalg.norm(a, axis=1) * np.linalg.norm(b, axis=1), 1e-18)
        return np.arccos(np.clip(cos, -1.0, 1.0))

    return np.minimum(np.minimum(corner(p, q, r), corner(q, r, p)), corner(r, p, q))


def flip_edges_to_even_valence(verts: np.ndarray, faces: np.ndarray, passes: int = 8) -> np.ndarray:
    """Flip edges where that brings the four vertices' valences closer to 6.

    Splits leave valence-4 vertices; flips even them out (V and F are unchanged).  A flip is
    taken only where the new edge is not already there, the two new triangles keep facing
    the same way and their smallest angle is no worse than before.
    """
    faces = faces.copy()
    V = len(verts)
    for _ in range(passes):
        edges, halves = edge_faces(faces, V)
        f1, c1 = halves[:, 0] // 3, halves[:, 0] % 3
        f2, c2 = halves[:, 1] // 3, halves[:, 1] % 3
        a, b = faces[f1, c1], faces[f1, (c1 + 1) % 3]
        c, d = faces[f1, (c1 + 2) % 3], faces[f2, (c2 + 2) % 3]
        val = np.bincount(faces.reshape(-1), minlength=V)
        dev = lambda x: (x - 6.0) ** 2  # noqa: E731
        gain = (
            dev(val[a])
            + dev(val[b])
            + dev(val[c])
            + dev(val[d])
            - dev(val[a] - 1)
            - dev(val[b] - 1)
            - dev(val[c] + 1)
            - dev(val[d] + 1)
        )
        existing = np.sort(edges[:, 0] * V + edges[:, 1])
        new_key = np.minimum(c, d) * V + np.maximum(c, d)
        pos = np.minimum(np.searchsorted(existing, new_key), len(existing) - 1)
        P = verts
        old_normal = np.cross(P[b] - P[a], P[c] - P[a]) + np.cross(P[a] - P[b], P[d] - P[b])
        n1, n2 = np.cross(P[d] - P[a], P[c] - P[a]), np.cross(P[b] - P[d], P[c] - P[d])
        unit = lambda x: x / np.maximum(np.linalg.norm(x, axis=1, keepdims=True), 1e-18)  # noqa: E731
        facing = np.minimum(np.sum(unit(n1) * unit(old_normal), 1), np.sum(unit(n2) * unit(old_normal), 1))
        old_angle = np.minimum(_min_angle(P[a], P[b], P[c]), _min_angle(P[b], P[a], P[d]))
        new_angle = np.minimum(_min_angle(P[a], P[d], P[c]), _min_angle(P[d], P[b], P[c]))
        ok = (gain > 0) & (existing[pos] != new_key) & (facing > 0.8) & (new_angle >= old_angle)
        candidates = np.flatnonzero(ok)
        candidates = candidates[np.lexsort((candidates, -gain[candidates]))]  # best first
        touched = np.zeros(V, dtype=bool)
        chosen = []
        for e in candidates:  # vertex-disjoint flips, so the valences above stay true
            quad = (a[e], b[e], c[e], d[e])
            if not touched[list(quad)].any():
                touched[list(quad)] = True
                chosen.append(e)
        if not chosen:
            break
        e = np.array(chosen)
        faces[f1[e]] = np.stack([a[e], d[e], c[e]], axis=1)
        faces[f2[e]] = np.stack([d[e], b[e], c[e]], axis=1)
    return faces


def vertex_normals(verts: np.ndarray, faces: np.ndarray) -> np.ndarray:
    """(V, 3) unit area-weighted vertex normals."""
    fn = np.cross(verts[faces[:, 1]] - verts[faces[:, 0]], verts[faces[:, 2]] - verts[faces[:, 0]])
    n = np.zeros_like(verts)
    for k in range(3):
        np.add.at(n, faces[:, k], fn)
    return n / np.maximum(np.linalg.norm(n, axis=1, keepdims=True), 1e-12)


def adjacency(faces: np.ndarray, num_vertices: int) -> sp.csr_matrix:
    """(V, V) symmetric 0/1 vertex adjacency of the mesh."""
    i = faces.reshape(-1)
    j = faces[:, [1, 2, 0]].reshape(-1)
    A = sp.coo_matrix(
        (np.ones(2 * len(i)), (np.concatenate([i, j]), np.concatenate([j, i]))), shape=(num_vertices, num_vertices)
    ).tocsr()
    A.data[:] = 1.0
    return A


def relax(sdf: BodySDF, verts: np.ndarray, faces: np.ndarray, iterations: int, step: float = 0.5) -> np.ndarray:
    """Tangential Laplacian smoothing, each step projected back onto the surface."""
    A = adjacency(faces, len(verts))
    inv_deg = 1.0 / np.asarray(A.sum(axis=1)).ravel()
    for _ in range(iterations):
        n = vertex_normals(verts, faces)
        lap = (A @ verts) * inv_deg[:, None] - verts
        lap -= np.sum(lap * n, axis=1, keepdims=True) * n
        verts = sdf.project(verts + step * lap)
    return verts


def build_surface(sdf: BodySDF, target_vertices: int, *, relax_iterations: int = 4) -> tuple[np.ndarray, np.ndarray]:
    """A closed genus-0 mesh of ``sdf``'s zero set with exactly ``target_vertices`` vertices.

    Returns (V, 3) float64 vertices [m] and (2 V - 4, 3) int64 outward-wound faces.
    """
    # Vertex count scales like spacing^-2: a few secant steps in log-log find a spacing that
    # lands in [0.90, 1.00] x target (the rest comes from edge splits).
    spacing, best = 0.02, None
    for _ in range(12):
        verts, faces = largest_component(*marching_cubes(sdf, spacing))
        V = len(verts)
        log.debug("marching cubes at %.5f m: %d vertices", spacing, V)
        if V <= target_vertices and (best is None or V > len(best[0])):
            best = (verts, faces)
        if 0.90 * target_vertices <= V <= target_vertices:
            break
        spacing *= np.sqrt(V / (0.95 * target_vertices))
    if best is None:
        raise RuntimeError("marching cubes never gave fewer vertices than the target")
    verts, faces = canonical_order(*best)
    euler = len(verts) - len(edge_faces(faces, len(verts))[0]) + len(faces)
    if euler != 2:
        raise RuntimeError(f"stand-in body surface has Euler number {euler}, not 2 (a tunnel or a hole)")
    verts = sdf.project(verts)
    verts, faces = split_longest_edges(sdf, verts, faces, target_vertices)
    verts = relax(sdf, verts, faces, relax_iterations)
    faces = flip_edges_to_even_valence(verts, faces)
    verts = relax(sdf, verts, faces, relax_iterations)
    return canonical_order(verts, faces)
