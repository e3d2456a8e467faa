//! A small headless z-buffer rasterizer for triangle meshes: RGB (Lambert shading), depth and
//! per-instance masks, parallel over images and over bands of rows with rayon.
//!
//! It exists so that rendering training data and ground-truth masks needs nothing beyond
//! `pip install` (no OpenGL, OSMesa or EGL).
//!
//! Conventions:
//! - A model point `X` (model units, e.g. mm) goes to the camera frame as `Xc = R X + t` and
//!   projects to `K Xc`; `K`'s last row must be `(0, 0, 1)`, so the projective depth is `Xc.z`.
//! - The centre of pixel `[row i, col j]` is `(x = j, y = i)` (OpenCV / BOP): pixel `[i, j]` is
//!   covered by a triangle when the point `(j, i)` lies inside its projection.
//! - Depth is the camera-frame `z` of the visible surface, interpolated perspective-correctly
//!   (`1/z` is affine in screen space); 0 where nothing was drawn.
//! - Instance ids: 0 = background, `k + 1` for the view's k-th instance.
//! - Near plane: a triangle with any vertex at `z < near` is discarded whole (no clipping).
//! - Backface culling is off by default (scanned meshes have inconsistent winding); shading is
//!   two-sided: the interpolated normal is flipped to face the camera.
//! - Shading: `colour * (ambient + (1 - ambient) * max(0, n . light))`, `light` the direction
//!   towards the light in the camera frame; vertex colours (or the instance's colour) are
//!   interpolated perspective-correctly, as are the area-weighted vertex normals. With
//!   `specular > 0` a white Blinn-Phong highlight, `specular * max(0, n . h)^shininess` (`h`
//!   halfway between the light and the camera), is added where the light reaches the surface.
//!
//! Output is a pure function of the inputs: triangles are visited in a fixed order in every band
//! and ties in depth go to the first triangle drawn, whatever the number of threads.
//!
//! The tree: [`scene`] (inputs, outputs, limits), [`error`], `check` (input checks), `geometry`
//! (vector helpers, normals), `raster` (triangle set-up, z-buffer and shading), and [`render`]
//! here, the entry point. Of the rest of the crate it uses only `alloc`.

mod check;
pub mod error;
mod geometry;
mod raster;
pub mod scene;
#[cfg(test)]
mod tests;

use crate::alloc::try_zeroed;
use crate::render::check::{check_mesh, check_params, check_sizes, check_view};
use crate::render::error::RenderError;
use crate::render::geometry::vertex_normals;
use crate::render::raster::render_view;
use crate::render::scene::{Frames, Mesh, RenderParams, View};
use rayon::prelude::*;

/// Render every view; the work runs on the current rayon pool (images and bands in parallel).
///
/// # Errors
/// [`RenderError::Parameter`] or [`RenderError::Shape`] naming the argument (`width`, `height`,
/// `light`, `ambient`, `specular`, `shininess`, `near`, `vertices`, `faces`, `colors`, `K`,
/// `mesh_ids`, `poses`, `meshes`); [`RenderError::OutOfMemory`] when the frames cannot be allocated.
pub fn render(
    meshes: &[Mesh<'_>],
    views: &[View<'_>],
    params: &RenderParams,
) -> Result<Frames, RenderError> {
    check_params(params)?;
    meshes
        .par_iter()
        .enumerate()
        .try_for_each(|(i, m)| check_mesh(i, m))?;
    for (i, v) in views.iter().enumerate() {
        check_view(i, v, meshes.len())?;
    }
    check_sizes(meshes, views, params)?;
    let mut used = vec![false; meshes.len()];
    for v in views {
        for i in v.instances {
            used[i.mesh] = true;
        }
    }
    let normals: Vec<Vec<f64>> = meshes
        .par_iter()
        .zip(&used)
        .map(|(m, &u)| if u { vertex_normals(m) } else { Vec::new() })
        .collect();
    let hw = params.width * params.height;
    let n = views.len();
    // fallible: a failed allocation is an error for the caller, not an abort of the process
    let mut rgb = try_zeroed::<u8>(n * hw * 3, "width")?;
    let mut depth = try_zeroed::<f32>(n * hw, "width")?;
    let mut instance = try_zeroed::<i32>(n * hw, "width")?;
    if n > 0 {
        rgb.par_chunks_mut(hw * 3)
            .zip(depth.par_chunks_mut(hw))
            .zip(instance.par_chunks_mut(hw))
            .zip(views.par_iter())
            .for_each(|(((c, d), s), v)| render_view(meshes, &normals, v, params, c, d, s));
    }
    Ok(Frames {
        n,
        width: params.width,
        height: params.height,
        rgb,
        depth,
        instance,
    })
}
