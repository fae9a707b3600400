//! Making a mesh file's triangles a closed, outward-oriented surface, or saying why not.
//!
//! Scanned and exported meshes are rarely clean: STL stores every triangle's corners
//! separately, CAD exports leave duplicate faces, and YCB's scans carry a few stray
//! two-triangle slivers beside the object. [`repair`] fixes what can be fixed without
//! guessing at the shape:
//!
//! 1. vertices closer than [`WELD_TOLERANCE_M`] are welded;
//! 2. triangles that collapse (repeated corner, zero area) and duplicates are dropped;
//! 3. connected pieces of at most [`SLIVER_MAX_TRIANGLES`] triangles beside a larger one
//!    are dropped (they enclose nothing);
//! 4. every piece is oriented consistently (flood fill over shared edges), then outward
//!    (positive enclosed volume).
//!
//! What is left must be closed and manifold (each edge shared by exactly two triangles) and
//! enclose at least [`MIN_VOLUME_M3`]; otherwise the mesh is refused with the counts that
//! show why ([`MeshError::NotClosed`], [`MeshError::TooThin`]). Non-finite coordinates and
//! out-of-range indices are refused before anything else.

use std::collections::HashMap;

use crate::error::MeshError;
use crate::mesh::TriMesh;

/// Vertices this close are one (metres; meshes are repaired after scaling to metres).
pub const WELD_TOLERANCE_M: f64 = 1e-7;
/// Connected pieces of at most this many triangles beside a larger piece are slivers.
pub const SLIVER_MAX_TRIANGLES: usize = 4;
/// The smallest enclosed volume of an object: 1 mm^3.
pub const MIN_VOLUME_M3: f64 = 1e-9;

/// What [`repair`] changed.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct RepairReport {
    /// Vertices merged into another.
    pub welded: usize,
    /// Degenerate or duplicate triangles dropped.
    pub dropped_triangles: usize,
    /// Sliver pieces dropped.
    pub dropped_slivers: usize,
    /// Triangles turned over to orient their piece consistently and outward.
    pub flipped: usize,
    /// Convex parts of an already decomposed file dropped for enclosing almost nothing
    /// (counted by the object loader, [`crate::mesh_object`]).
    pub dropped_parts: usize,
}

impl RepairReport {
    /// Whether the mesh was clean.
    pub fn is_clean(&self) -> bool {
        *self == RepairReport::default()
    }
}

/// The repaired mesh (only the vertices it uses) and what was changed (see the module docs).
pub fn repair(mesh: &TriMesh) -> Result<(TriMesh, RepairReport), MeshError> {
    if mesh.triangles.is_empty() {
        return Err(MeshError::Empty);
    }
    let n = mesh.vertices_m.len();
    for (t, tri) in mesh.triangles.iter().enumerate() {
        if let Some(&v) = tri.iter().find(|&&v| v as usize >= n) {
            return Err(MeshError::BadIndex { triangle: t, vertex: v, vertices: n });
        }
    }
    let mut used = vec![false; n];
    mesh.triangles.iter().flatten().for_each(|&v| used[v as usize] = true);
    if let Some(index) = (0..n).find(|&i| used[i] && mesh.vertices_m[i].iter().any(|c| !c.is_finite())) {
        return Err(MeshError::NonFinite { index, value: mesh.vertices_m[index] });
    }
    let mut report = RepairReport::default();

    // 1. Weld on a grid of the tolerance.
    let mut cell_of: HashMap<[i64; 3], u32> = HashMap::new();
    let mut vertices_m = Vec::new();
    let mut remap = vec![u32::MAX; n];
    for i in (0..n).filter(|&i| used[i]) {
        let v = mesh.vertices_m[i];
        let key = v.map(|c| (c / WELD_TOLERANCE_M).round() as i64);
        remap[i] = *cell_of.entry(key).or_insert_with(|| {
            vertices_m.push(v);
            (vertices_m.len() - 1) as u32
        });
    }
    report.welded = used.iter().filter(|&&u| u).count() - vertices_m.len();

    // 2. Degenerate triangles; of triangles on the same three corners, a duplicate is
    // dropped and a back-to-back pair (a zero-volume fin, as in YCB's scans) goes whole.
    let mut by_corners: HashMap<[u32; 3], usize> = HashMap::new();
    let mut slots: Vec<Option<[u32; 3]>> = Vec::with_capacity(mesh.triangles.len());
    let min_area2 = WELD_TOLERANCE_M.powi(4);
    for tri in &mesh.triangles {
        let t = tri.map(|v| remap[v as usize]);
        let mut key = t;
        key.sort_unstable();
        let [a, b, c] = t.map(|i| nalgebra::Vector3::from(vertices_m[i as usize]));
        if key[0] == key[1] || key[1] == key[2] || (b - a).cross(&(c - a)).norm_squared() < min_area2 {
            report.dropped_triangles += 1;
            continue;
        }
        match by_corners.get(&key) {
            Some(&k) => {
                report.dropped_triangles += 1;
                if slots[k].is_some_and(|f| !same_turn(&f, &t)) {
                    slots[k] = None;
                    report.dropped_triangles += 1;
                }
            }
            None => {
                by_corners.insert(key, slots.len());
                slots.push(Some(t));
            }
        }
    }
    let triangles: Vec<[u32; 3]> = slots.into_iter().flatten().collect();
    if triangles.is_empty() {
        return Err(MeshError::Empty);
    }

    // 3. Pieces (triangles connected through shared vertices); slivers dropped.
    let pieces = pieces(vertices_m.len(), &triangles);
    let largest = pieces.iter().map(Vec::len).max().unwrap_or(0);
    let mut kept: Vec<Vec<usize>> = Vec::new();
    for p in pieces {
        if p.len() <= SLIVER_MAX_TRIANGLES && largest > SLIVER_MAX_TRIANGLES {
            report.dropped_slivers += 1;
        } else {
            kept.push(p);
        }
    }

    // 4. Orientation per piece, then the closed-manifold check.
    let mut out = Vec::with_capacity(triangles.len());
    let (mut open_edges, mut non_manifold_edges) = (0, 0);
    for piece in &kept {
        let mut tris: Vec<[u32; 3]> = piece.iter().map(|&t| triangles[t]).collect();
        report.flipped += orient_consistently(&mut tris);
        let (open, bad) = edge_defects(&tris);
        open_edges += open;
        non_manifold_edges += bad;
        if open == 0 && bad == 0 && compact(&vertices_m, &tris).mass_properties().volume_m3 < 0.0 {
            tris.iter_mut().for_each(|t| t.swap(1, 2));
            report.flipped += tris.len();
        }
        out.extend(tris);
    }
    if open_edges > 0 || non_manifold_edges > 0 {
        return Err(MeshError::NotClosed {
            open_edges,
            non_manifold_edges,
            welded: report.welded,
            dropped_triangles: report.dropped_triangles,
            dropped_slivers: report.dropped_slivers,
        });
    }
    let repaired = compact(&vertices_m, &out);
    let volume_m3 = repaired.mass_properties().volume_m3;
    if volume_m3 < MIN_VOLUME_M3 {
        return Err(MeshError::TooThin { volume_m3, min_m3: MIN_VOLUME_M3 });
    }
    Ok((repaired, report))
}

/// Whether `a` and `b` (on the same corners) go round the same way.
fn same_turn(a: &[u32; 3], b: &[u32; 3]) -> bool {
    (0..3).any(|k| a[k] == b[0] && a[(k + 1) % 3] == b[1])
}

/// Triangle indices grouped by connected piece: triangles sharing an edge (union-find), so
/// a sliver touching the surface at one corner is a piece of its own.
fn pieces(_vertex_count: usize, triangles: &[[u32; 3]]) -> Vec<Vec<usize>> {
    let mut parent: Vec<usize> = (0..triangles.len()).collect();
    fn find(parent: &mut [usize], mut v: usize) -> usize {
        while parent[v] != v {
            parent[v] = parent[parent[v]];
            v = parent[v];
        }
        v
    }
    let mut first_on_edge: HashMap<(u32, u32), usize> = HashMap::new();
    for (i, t) in triangles.iter().enumerate() {
        for k in 0..3 {
            let (a, b) = (t[k], t[(k + 1) % 3]);
            match first_on_edge.get(&(a.min(b), a.max(b))) {
                Some(&j) => {
                    let (ri, rj) = (find(&mut parent, i), find(&mut parent, j));
                    parent[ri] = rj;
                }
                None => {
                    first_on_edge.insert((a.min(b), a.max(b)), i);
                }
            }
        }
    }
    let mut by_root: HashMap<usize, Vec<usize>> = HashMap::new();
    for i in 0..triangles.len() {
        by_root.entry(find(&mut parent, i)).or_default().push(i);
    }
    let mut out: Vec<Vec<usize>> = by_root.into_values().collect();
    out.sort_by_key(|p| p[0]);
    out
}

/// Turns triangles over so that every edge shared by two triangles is walked in opposite
/// directions (flood fill from each piece's first triangle); returns how many were turned.
fn orient_consistently(tris: &mut [[u32; 3]]) -> usize {
    let mut by_edge: HashMap<(u32, u32), Vec<usize>> = HashMap::new();
    for (i, t) in tris.iter().enumerate() {
        for k in 0..3 {
            let (a, b) = (t[k], t[(k + 1) % 3]);
            by_edge.entry((a.min(b), a.max(b))).or_default().push(i);
        }
    }
    let directed = |t: &[u32; 3], a: u32, b: u32| (0..3).any(|k| t[k] == a && t[(k + 1) % 3] == b);
    let mut done = vec![false; tris.len()];
    let mut flipped = 0;
    for start in 0..tris.len() {
        if done[start] {
            continue;
        }
        done[start] = true;
        let mut stack = vec![start];
        while let Some(i) = stack.pop() {
            let t = tris[i];
            for k in 0..3 {
                let (a, b) = (t[k], t[(k + 1) % 3]);
                let Some(neighbours) = by_edge.get(&(a.min(b), a.max(b))) else { continue };
                // Only a manifold edge says how its neighbour must turn.
                if neighbours.len() != 2 {
                    continue;
                }
                for &j in neighbours {
                    if j == i || done[j] {
                        continue;
                    }
                    if directed(&tris[j], a, b) {
                        tris[j].swap(1, 2);
                        flipped += 1;
                    }
                    done[j] = true;
                    stack.push(j);
                }
            }
        }
    }
    flipped
}

/// `(open edges, non-manifold edges)`: edges of one triangle, and edges of more than two
/// or of two walked the same way.
fn edge_defects(tris: &[[u32; 3]]) -> (usize, usize) {
    let mut edges: HashMap<(u32, u32), (u32, i32)> = HashMap::new();
    for t in tris {
        for k in 0..3 {
            let (a, b) = (t[k], t[(k + 1) % 3]);
            let e = edges.entry((a.min(b), a.max(b))).or_default();
            e.0 += 1;
            e.1 += if a < b { 1 } else { -1 };
        }
    }
    let open = edges.values().filter(|(n, _)| *n == 1).count();
    let bad = edges.values().filter(|(n, dir)| *n > 2 || (*n == 2 && *dir != 0)).count();
    (open, bad)
}

/// Only the vertices `tris` use, renumbered in first-use order.
fn compact(vertices_m: &[[f64; 3]], tris: &[[u32; 3]]) -> TriMesh {
    let mut remap = vec![u32::MAX; vertices_m.len()];
    let mut out = TriMesh::default();
    for t in tris {
        let nt = t.map(|v| {
            if remap[v as usize] == u32::MAX {
                remap[v as usize] = out.vertices_m.len() as u32;
                out.vertices_m.push(vertices_m[v as usize]);
            }
            remap[v as usize]
        });
        out.triangles.push(nt);
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::mesh::tests::box_mesh;

    /// The box as STL stores it: three fresh vertices per triangle.
    fn unwelded(m: &TriMesh) -> TriMesh {
        let mut out = TriMesh::default();
        for t in &m.triangles {
            let base = out.vertices_m.len() as u32;
            out.vertices_m.extend(t.map(|i| m.vertices_m[i as usize]));
            out.triangles.push([base, base + 1, base + 2]);
        }
        out
    }

    #[test]
    fn a_clean_box_is_unchanged() {
        let (m, r) = repair(&box_mesh(0.02, 0.03, 0.04)).unwrap();
        assert!(r.is_clean(), "{r:?}");
        assert!((m.mass_properties().volume_m3 - 2.4e-5).abs() < 1e-15);
    }

    #[test]
    fn welds_drops_slivers_duplicates_and_turns_faces_outward() {
        let mut m = unwelded(&box_mesh(0.02, 0.03, 0.04));
        // One triangle turned over, one duplicated, one degenerate, a two-triangle sliver
        // touching the box at a corner, and a back-to-back fin there.
        m.triangles[3].swap(0, 1);
        m.triangles.push(m.triangles[5]);
        m.triangles.push([0, 0, 1]);
        let s = m.vertices_m.len() as u32;
        m.vertices_m.extend([[-0.01, 0.0, 0.0], [0.0, -0.01, 0.0], [-0.01, -0.01, 0.0]]);
        m.triangles.extend([[0, s, s + 1], [s, s + 2, s + 1]]);
        let f = m.vertices_m.len() as u32;
        m.vertices_m.extend([[-0.01, 0.0, -0.01], [0.0, 0.0, -0.01]]);
        m.triangles.extend([[0, f, f + 1], [0, f + 1, f]]);
        let (fixed, r) = repair(&m).unwrap();
        assert_eq!(r.welded, 36 - 8);
        assert_eq!(r.dropped_triangles, 4);
        assert_eq!(r.dropped_slivers, 1);
        assert_eq!(r.flipped, 1);
        assert_eq!((fixed.vertices_m.len(), fixed.triangles.len()), (8, 12));
        assert!((fixed.mass_properties().volume_m3 - 2.4e-5).abs() < 1e-15);

        // An inside-out box is turned outward.
        let mut inside_out = box_mesh(0.02, 0.03, 0.04);
        inside_out.triangles.iter_mut().for_each(|t| t.swap(1, 2));
        let (fixed, r) = repair(&inside_out).unwrap();
        assert_eq!(r.flipped, 12);
        assert!(fixed.mass_properties().volume_m3 > 0.0);
    }

    #[test]
    fn what_cannot_be_repaired_is_refused_with_its_cause() {
        let mut open = box_mesh(0.02, 0.03, 0.04);
        open.triangles.truncate(10);
        let e = repair(&open).unwrap_err();
        assert!(matches!(e, MeshError::NotClosed { open_edges: 4, non_manifold_edges: 0, .. }), "{e}");
        assert!(e.to_string().contains("4 open"), "{e}");

        let mut nan = box_mesh(0.02, 0.03, 0.04);
        nan.vertices_m[3][1] = f64::NAN;
        assert!(matches!(repair(&nan), Err(MeshError::NonFinite { index: 3, .. })));

        let mut bad = box_mesh(0.02, 0.03, 0.04);
        bad.triangles[0][2] = 99;
        assert!(matches!(repair(&bad), Err(MeshError::BadIndex { triangle: 0, vertex: 99, vertices: 8 })));

        assert!(matches!(repair(&TriMesh::default()), Err(MeshError::Empty)));
        let tiny = box_mesh(0.0005, 0.0005, 0.0005);
        assert!(matches!(repair(&tiny), Err(MeshError::TooThin { .. })));
    }
}
