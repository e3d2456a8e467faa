//! The rasterizer: per view, transform the instances' vertices and set up their triangles, bin
//! them by bands of rows, then per band a z-buffer pass (nearest triangle per pixel, ties to the
//! first drawn) and a shading pass (perspective-correct colours and normals, two-sided Lambert,
//! an optional Blinn-Phong highlight).

use crate::render::geometry::{cross, dot, inverse_k, rot, sub, vert};
use crate::render::scene::{Mesh, RenderParams, View};
use rayon::prelude::*;

/// Rows per band of the within-image parallelism.
const BAND: usize = 16;
/// Barycentric slack so that shared edges leave no cracks from rounding.
const EDGE_EPS: f64 = -1e-9;

/// A triangle set up for rasterisation: barycentric `b_k = a[k] * x + b[k] * y + c[k]`.
struct Tri {
    v: [u32; 3],
    inst: u32,
    a: [f64; 3],
    b: [f64; 3],
    c: [f64; 3],
    iz: [f64; 3],
    face_normal: [f64; 3],
    x0: usize,
    x1: usize,
    y0: usize,
    y1: usize,
}

/// Per-view transformed vertices of all instances, concatenated.
struct Verts {
    cam: Vec<[f64; 3]>,
    normal: Vec<[f64; 3]>,
    color: Vec<[f32; 3]>,
}

/// Set up one triangle (camera-frame corners `pc`, per-view vertex indices `idx`) or drop it:
/// behind the near plane, culled, degenerate, or covering no pixel centre.
fn setup_tri(
    idx: [usize; 3],
    pc: [[f64; 3]; 3],
    inst: u32,
    k: &[f64; 9],
    p: &RenderParams,
) -> Option<Tri> {
    if pc.iter().any(|q| q[2] < p.near) {
        return None;
    }
    let face_normal = cross(sub(pc[1], pc[0]), sub(pc[2], pc[0]));
    if p.cull_backfaces && dot(face_normal, pc[0]) >= 0.0 {
        return None; // the face's front side looks away from the camera
    }
    let mut sx = [0.0; 3];
    let mut sy = [0.0; 3];
    for (j, q) in pc.iter().enumerate() {
        sx[j] = (k[0] * q[0] + k[1] * q[1] + k[2] * q[2]) / q[2];
        sy[j] = (k[3] * q[0] + k[4] * q[1] + k[5] * q[2]) / q[2];
    }
    let area = (sx[1] - sx[0]) * (sy[2] - sy[0]) - (sx[2] - sx[0]) * (sy[1] - sy[0]);
    if area.abs() < 1e-12 || !area.is_finite() {
        return None;
    }
    let (w, h) = (p.width as f64, p.height as f64);
    let (xmin, xmax) = (sx[0].min(sx[1]).min(sx[2]), sx[0].max(sx[1]).max(sx[2]));
    let (ymin, ymax) = (sy[0].min(sy[1]).min(sy[2]), sy[0].max(sy[1]).max(sy[2]));
    let (fx0, fx1) = (xmin.ceil().max(0.0), xmax.floor().min(w - 1.0));
    let (fy0, fy1) = (ymin.ceil().max(0.0), ymax.floor().min(h - 1.0));
    if fx0 > fx1 || fy0 > fy1 {
        return None;
    }
    // b_k = edge(p_{k+1}, p_{k+2}, (x, y)) / area, edge(a, b, q) = (b-a) x (q-a).
    let inv = 1.0 / area;
    let mut a = [0.0; 3];
    let mut b = [0.0; 3];
    let mut c = [0.0; 3];
    for j in 0..3 {
        let (i1, i2) = ((j + 1) % 3, (j + 2) % 3);
        let (ex, ey) = (sx[i2] - sx[i1], sy[i2] - sy[i1]);
        a[j] = -ey * inv;
        b[j] = ex * inv;
        c[j] = (ey * sx[i1] - ex * sy[i1]) * inv;
    }
    Some(Tri {
        v: [idx[0] as u32, idx[1] as u32, idx[2] as u32],
        inst,
        a,
        b,
        c,
        iz: [1.0 / pc[0][2], 1.0 / pc[1][2], 1.0 / pc[2][2]],
        face_normal,
        x0: fx0 as usize,
        x1: fx1 as usize,
        y0: fy0 as usize,
        y1: fy1 as usize,
    })
}

/// Transform every instance's vertices and set up its triangles (parallel, order kept).
fn prepare(
    meshes: &[Mesh<'_>],
    normals: &[Vec<f64>],
    view: &View<'_>,
    p: &RenderParams,
) -> (Verts, Vec<Tri>) {
    let k = view.intrinsics;
    let total: usize = view
        .instances
        .iter()
        .map(|i| meshes[i.mesh].vertices.len() / 3)
        .sum();
    let mut verts = Verts {
        cam: Vec::with_capacity(total),
        normal: Vec::with_capacity(total),
        color: Vec::with_capacity(total),
    };
    let mut tris = Vec::new();
    for (ii, inst) in view.instances.iter().enumerate() {
        let m = &meshes[inst.mesh];
        let nv = m.vertices.len() / 3;
        let base = verts.cam.len();
        let (r, t) = (&inst.rotation, inst.translation);
        verts.cam.par_extend((0..nv).into_par_iter().map(|vi| {
            let x = rot(r, vert(m.vertices, vi));
            [x[0] + t[0], x[1] + t[1], x[2] + t[2]]
        }));
        let nrm = &normals[inst.mesh];
        verts
            .normal
            .par_extend((0..nv).into_par_iter().map(|vi| rot(r, vert(nrm, vi))));
        match (inst.color, m.colors) {
            (Some(c), _) => verts.color.extend(std::iter::repeat_n(c, nv)),
            (None, Some(c)) => verts
                .color
                .extend(c.chunks_exact(3).map(|c| [c[0], c[1], c[2]])),
            (None, None) => verts.color.extend(std::iter::repeat_n(p.default_color, nv)),
        }
        let cam = &verts.cam;
        tris.par_extend(m.faces.par_chunks_exact(3).filter_map(|f| {
            let idx = [
                base + f[0] as usize,
                base + f[1] as usize,
                base + f[2] as usize,
            ];
            let pc = [cam[idx[0]], cam[idx[1]], cam[idx[2]]];
            setup_tri(idx, pc, ii as u32, &k, p)
        }));
    }
    (verts, tris)
}

#[inline]
fn bary(t: &Tri, x: f64, y: f64) -> [f64; 3] {
    [
        t.a[0] * x + t.b[0] * y + t.c[0],
        t.a[1] * x + t.b[1] * y + t.c[1],
        t.a[2] * x + t.b[2] * y + t.c[2],
    ]
}

#[allow(clippy::too_many_arguments)]
fn render_band(
    verts: &Verts,
    tris: &[Tri],
    bin: &[u32],
    kinv: &[f64; 9],
    light: [f64; 3],
    p: &RenderParams,
    row0: usize,
    rgb: &mut [u8],
    depth: &mut [f32],
    inst: &mut [i32],
) {
    let w = p.width;
    let rows = depth.len() / w;
    let row1 = row0 + rows;
    // 1/z buffer: larger is nearer, 0 = nothing drawn
    let mut izbuf = vec![0.0f64; rows * w];
    let mut id = vec![u32::MAX; rows * w];
    for &ti in bin {
        let t = &tris[ti as usize];
        for y in t.y0.max(row0)..=t.y1.min(row1 - 1) {
            let fy = y as f64;
            // the row's span where all three barycentrics are >= EDGE_EPS (a little wider, to be
            // safe from rounding: every pixel is still tested below)
            let (mut lo, mut hi) = (t.x0 as f64, t.x1 as f64);
            for k in 0..3 {
                let r = t.b[k] * fy + t.c[k];
                if t.a[k] > 0.0 {
                    lo = lo.max(((EDGE_EPS - r) / t.a[k]).floor());
                } else if t.a[k] < 0.0 {
                    hi = hi.min(((EDGE_EPS - r) / t.a[k]).ceil());
                } else if r < EDGE_EPS {
                    hi = -1.0;
                }
            }
            if lo > hi {
                continue;
            }
            let off = (y - row0) * w;
            for x in lo as usize..=hi as usize {
                let bc = bary(t, x as f64, fy);
                if bc[0] < EDGE_EPS || bc[1] < EDGE_EPS || bc[2] < EDGE_EPS {
                    continue;
                }
                let iz = bc[0] * t.iz[0] + bc[1] * t.iz[1] + bc[2] * t.iz[2];
                let o = off + x;
                if iz > izbuf[o] {
                    izbuf[o] = iz;
                    id[o] = ti;
                }
            }
        }
    }
    let amb = p.ambient;
    for o in 0..rows * w {
        let ti = id[o];
        if ti == u32::MAX {
            depth[o] = 0.0;
            inst[o] = 0;
            rgb[3 * o..3 * o + 3].fill(0);
            continue;
        }
        let t = &tris[ti as usize];
        let (x, y) = ((o % w) as f64, (row0 + o / w) as f64);
        let bc = bary(t, x, y);
        let z = 1.0 / izbuf[o];
        // perspective-correct weights
        let wts = [
            bc[0] * t.iz[0] * z,
            bc[1] * t.iz[1] * z,
            bc[2] * t.iz[2] * z,
        ];
        let mut n = [0.0; 3];
        let mut col = [0.0f64; 3];
        for (&vi, &wj) in t.v.iter().zip(&wts) {
            let (vn, vc) = (verts.normal[vi as usize], verts.color[vi as usize]);
            for d in 0..3 {
                n[d] += wj * vn[d];
                col[d] += wj * vc[d] as f64;
            }
        }
        let mut nn = dot(n, n).sqrt();
        if nn.is_nan() || nn <= 1e-12 * (1.0 + dot(t.face_normal, t.face_normal).sqrt()) {
            n = t.face_normal;
            nn = dot(n, n).sqrt();
        }
        // towards the camera: minus the ray through the pixel
        let ray = rot(kinv, [x, y, 1.0]);
        let mut cosl = if nn > 0.0 { dot(n, light) / nn } else { 0.0 };
        // two-sided: use the side facing the camera
        let side = if dot(n, ray) > 0.0 { -1.0 } else { 1.0 };
        cosl *= side;
        let shade = amb + (1.0 - amb) * cosl.max(0.0);
        // Blinn-Phong: a white highlight where the normal halves light and view; real plastic and
        // metal show one, and a network trained on Lambert alone has never seen it
        let mut highlight = 0.0;
        if p.specular > 0.0 && cosl > 0.0 {
            let rn = dot(ray, ray).sqrt();
            let h = [
                light[0] - ray[0] / rn,
                light[1] - ray[1] / rn,
                light[2] - ray[2] / rn,
            ];
            let hn = dot(h, h).sqrt();
            if hn > 0.0 {
                let cosh = side * dot(n, h) / (nn * hn);
                if cosh > 0.0 {
                    highlight = p.specular * cosh.powf(p.shininess);
                }
            }
        }
        for d in 0..3 {
            let v = col[d] * shade + highlight;
            rgb[3 * o + d] = (v * 255.0).round().clamp(0.0, 255.0) as u8;
        }
        depth[o] = z as f32;
        inst[o] = t.inst as i32 + 1;
    }
}

pub(crate) fn render_view(
    meshes: &[Mesh<'_>],
    normals: &[Vec<f64>],
    view: &View<'_>,
    p: &RenderParams,
    rgb: &mut [u8],
    depth: &mut [f32],
    inst: &mut [i32],
) {
    let (verts, tris) = prepare(meshes, normals, view, p);
    let kinv = inverse_k(&view.intrinsics);
    let l = p.light;
    let ln = dot(l, l).sqrt();
    let light = [l[0] / ln, l[1] / ln, l[2] / ln];
    let w = p.width;
    // bin triangles by band, in triangle order (so the result does not depend on threads)
    let n_bands = p.height.div_ceil(BAND);
    let mut bins: Vec<Vec<u32>> = vec![Vec::new(); n_bands];
    for (ti, t) in tris.iter().enumerate() {
        for bin in &mut bins[t.y0 / BAND..=t.y1 / BAND] {
            bin.push(ti as u32);
        }
    }
    rgb.par_chunks_mut(BAND * w * 3)
        .zip(depth.par_chunks_mut(BAND * w))
        .zip(inst.par_chunks_mut(BAND * w))
        .zip(bins.par_iter())
        .enumerate()
        .for_each(|(bi, (((c, d), s), bin))| {
            render_band(&verts, &tris, bin, &kinv, light, p, bi * BAND, c, d, s)
        });
}
