//! The renderer's input checks: settings, meshes (shapes, finite values, face indices), views
//! (intrinsics, mesh ids, poses, colours) and the size of the output, each error naming its
//! argument.

use crate::render::error::RenderError;
use crate::render::scene::{Mesh, RenderParams, View, MAX_OUTPUT_BYTES, MAX_SIZE};

fn param(arg: &'static str, expected: &'static str, got: String) -> RenderError {
    RenderError::Parameter { arg, expected, got }
}

pub(crate) fn check_params(p: &RenderParams) -> Result<(), RenderError> {
    if p.width == 0 || p.width > MAX_SIZE {
        return Err(param("width", "1 <= width <= 16384", p.width.to_string()));
    }
    if p.height == 0 || p.height > MAX_SIZE {
        return Err(param(
            "height",
            "1 <= height <= 16384",
            p.height.to_string(),
        ));
    }
    let l = p.light;
    let ln = (l[0] * l[0] + l[1] * l[1] + l[2] * l[2]).sqrt();
    if !ln.is_finite() || ln == 0.0 {
        return Err(param(
            "light",
            "a finite nonzero direction",
            format!("{l:?}"),
        ));
    }
    if !(0.0..=1.0).contains(&p.ambient) {
        return Err(param("ambient", "a value in [0, 1]", p.ambient.to_string()));
    }
    if !(0.0..=1.0).contains(&p.specular) {
        return Err(param(
            "specular",
            "a value in [0, 1]",
            p.specular.to_string(),
        ));
    }
    if !(p.shininess.is_finite() && p.shininess > 0.0) {
        return Err(param(
            "shininess",
            "a finite value > 0",
            p.shininess.to_string(),
        ));
    }
    if !(p.near.is_finite() && p.near > 0.0) {
        return Err(param("near", "a finite value > 0", p.near.to_string()));
    }
    if p.default_color.iter().any(|c| !c.is_finite()) {
        return Err(param(
            "default_color",
            "finite RGB",
            format!("{:?}", p.default_color),
        ));
    }
    Ok(())
}

pub(crate) fn check_mesh(i: usize, m: &Mesh<'_>) -> Result<(), RenderError> {
    if !m.vertices.len().is_multiple_of(3) {
        return Err(RenderError::Shape {
            arg: "vertices",
            expected: "a multiple of 3 values (V, 3)".into(),
            got: format!("{} values in mesh {i}", m.vertices.len()),
        });
    }
    if !m.faces.len().is_multiple_of(3) {
        return Err(RenderError::Shape {
            arg: "faces",
            expected: "a multiple of 3 indices (F, 3)".into(),
            got: format!("{} indices in mesh {i}", m.faces.len()),
        });
    }
    if let Some(c) = m.colors {
        if c.len() != m.vertices.len() {
            return Err(RenderError::Shape {
                arg: "colors",
                expected: format!("{} values (V, 3) to match vertices", m.vertices.len()),
                got: format!("{} values in mesh {i}", c.len()),
            });
        }
        if c.iter().any(|v| !v.is_finite()) {
            return Err(param(
                "colors",
                "finite values",
                format!("a NaN or inf in mesh {i}"),
            ));
        }
    }
    if let Some(v) = m.vertices.iter().find(|v| !v.is_finite()) {
        return Err(param(
            "vertices",
            "finite values",
            format!("{v} in mesh {i}"),
        ));
    }
    let nv = (m.vertices.len() / 3) as i64;
    if let Some(f) = m.faces.iter().find(|&&f| f < 0 || f >= nv) {
        return Err(param(
            "faces",
            "vertex indices in [0, V)",
            format!("index {f} in mesh {i} with V = {nv}"),
        ));
    }
    Ok(())
}

pub(crate) fn check_view(i: usize, v: &View<'_>, n_meshes: usize) -> Result<(), RenderError> {
    let k = v.intrinsics;
    if k.iter().any(|x| !x.is_finite()) || k[6] != 0.0 || k[7] != 0.0 || k[8] != 1.0 {
        return Err(param(
            "K",
            "finite intrinsics with last row (0, 0, 1)",
            format!("{k:?} for image {i}"),
        ));
    }
    let det = k[0] * k[4] - k[1] * k[3];
    if det == 0.0 {
        return Err(param(
            "K",
            "an invertible matrix",
            format!("{k:?} for image {i}"),
        ));
    }
    for (j, inst) in v.instances.iter().enumerate() {
        if inst.mesh >= n_meshes {
            return Err(param(
                "mesh_ids",
                "indices into meshes",
                format!(
                    "{} for instance {j} of image {i} with {n_meshes} meshes",
                    inst.mesh
                ),
            ));
        }
        if inst
            .rotation
            .iter()
            .chain(&inst.translation)
            .any(|x| !x.is_finite())
        {
            return Err(param(
                "poses",
                "finite R and t",
                format!("a NaN or inf for instance {j} of image {i}"),
            ));
        }
        if let Some(c) = inst.color {
            if c.iter().any(|x| !x.is_finite()) {
                return Err(param(
                    "colors",
                    "finite RGB",
                    format!("{c:?} for instance {j} of image {i}"),
                ));
            }
        }
    }
    Ok(())
}

/// The sizes the renderer can hold: per image fewer than 2^31 vertices and triangles (they are
/// indexed by u32), and at most [`MAX_OUTPUT_BYTES`] of frames in all.
pub(crate) fn check_sizes(
    meshes: &[Mesh<'_>],
    views: &[View<'_>],
    params: &RenderParams,
) -> Result<(), RenderError> {
    // per image: vertex and triangle indices are stored as u32
    let most = views
        .iter()
        .map(|v| {
            v.instances
                .iter()
                .map(|i| meshes[i.mesh].vertices.len() / 3 + meshes[i.mesh].faces.len() / 3)
                .sum::<usize>()
        })
        .max()
        .unwrap_or(0);
    if most > u32::MAX as usize / 2 {
        return Err(param(
            "meshes",
            "fewer than 2^31 vertices and triangles per image",
            most.to_string(),
        ));
    }
    // the outputs take 11 bytes per pixel: refuse what cannot be allocated rather than abort
    let bytes = views
        .len()
        .checked_mul(params.width * params.height)
        .and_then(|p| p.checked_mul(11));
    if !matches!(bytes, Some(b) if b <= MAX_OUTPUT_BYTES) {
        return Err(param(
            "poses",
            "at most 2^36 bytes of output (N * H * W * 11); render fewer images per call",
            format!(
                "{} images of {}x{}",
                views.len(),
                params.width,
                params.height
            ),
        ));
    }
    Ok(())
}
