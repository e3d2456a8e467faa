//! Small 3D vector helpers, the inverse of an intrinsic matrix, and area-weighted vertex normals.

use crate::render::scene::Mesh;

#[inline]
pub(crate) fn sub(a: [f64; 3], b: [f64; 3]) -> [f64; 3] {
    [a[0] - b[0], a[1] - b[1], a[2] - b[2]]
}

#[inline]
pub(crate) fn cross(a: [f64; 3], b: [f64; 3]) -> [f64; 3] {
    [
        a[1] * b[2] - a[2] * b[1],
        a[2] * b[0] - a[0] * b[2],
        a[0] * b[1] - a[1] * b[0],
    ]
}

#[inline]
pub(crate) fn dot(a: [f64; 3], b: [f64; 3]) -> f64 {
    a[0] * b[0] + a[1] * b[1] + a[2] * b[2]
}

#[inline]
pub(crate) fn vert(v: &[f64], i: usize) -> [f64; 3] {
    [v[3 * i], v[3 * i + 1], v[3 * i + 2]]
}

#[inline]
pub(crate) fn rot(r: &[f64; 9], x: [f64; 3]) -> [f64; 3] {
    [
        r[0] * x[0] + r[1] * x[1] + r[2] * x[2],
        r[3] * x[0] + r[4] * x[1] + r[5] * x[2],
        r[6] * x[0] + r[7] * x[1] + r[8] * x[2],
    ]
}

/// Area-weighted vertex normals (unnormalised sums of face cross products), V * 3.
pub(crate) fn vertex_normals(m: &Mesh<'_>) -> Vec<f64> {
    let mut n = vec![0.0; m.vertices.len()];
    for f in m.faces.chunks_exact(3) {
        let (a, b, c) = (f[0] as usize, f[1] as usize, f[2] as usize);
        let p0 = vert(m.vertices, a);
        let fnrm = cross(sub(vert(m.vertices, b), p0), sub(vert(m.vertices, c), p0));
        for &i in &[a, b, c] {
            for d in 0..3 {
                n[3 * i + d] += fnrm[d];
            }
        }
    }
    n
}

pub(crate) fn inverse_k(k: &[f64; 9]) -> [f64; 9] {
    // upper-triangular-ish with last row (0, 0, 1): invert the 2x2 block
    let det = k[0] * k[4] - k[1] * k[3];
    let (i00, i01, i10, i11) = (k[4] / det, -k[1] / det, -k[3] / det, k[0] / det);
    [
        i00,
        i01,
        -(i00 * k[2] + i01 * k[5]),
        i10,
        i11,
        -(i10 * k[2] + i11 * k[5]),
        0.0,
        0.0,
        1.0,
    ]
}
