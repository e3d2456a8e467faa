//! Bindings for the headless rasterizer (`kdfvote_core::render`); `kdfvote.data.render` is the
//! Python API over them.

use crate::args;
use crate::errors::run_detached;
use kdfvote_core::render::render;
use kdfvote_core::render::scene::{Instance, Mesh, RenderParams, View};
use numpy::{
    IntoPyArray, PyArray3, PyArray4, PyArrayMethods, PyReadonlyArray1, PyReadonlyArray2,
    PyReadonlyArray3, PyUntypedArrayMethods,
};
use pyo3::exceptions::PyValueError;
use pyo3::prelude::*;

fn slice<'a, T: numpy::Element, D: numpy::ndarray::Dimension>(
    arr: &'a numpy::PyReadonlyArray<'_, T, D>,
    arg: &str,
) -> PyResult<&'a [T]> {
    arr.as_slice()
        .map_err(|_| PyValueError::new_err(format!("{arg}: expected a C-contiguous array")))
}

fn shape_err(arg: &str, expected: String, got: &[usize]) -> PyErr {
    PyValueError::new_err(format!("{arg}: expected shape {expected}, got {got:?}"))
}

type Rendered<'py> = (
    Bound<'py, PyArray4<u8>>,
    Bound<'py, PyArray3<f32>>,
    Bound<'py, PyArray3<i32>>,
);

/// Render N images of meshes placed by poses with a z-buffer.
///
/// vertices[m] (V, 3) float64, faces[m] (F, 3) int64, colors[m] (V, 3) float32 or None;
/// mesh_ids (I,) int64, poses (I, 3, 4) float64 [R | t], instance_colors (I, 3) float32 (NaN row =
/// the mesh's own colours); counts (N,) int64 instances per image (they take mesh_ids in order);
/// intrinsics (N, 3, 3) float64. Returns rgb (N, H, W, 3) uint8, depth (N, H, W) float32 (0 =
/// background) and instance (N, H, W) int32 (0 = background, k + 1 = k-th instance of the image).
#[pyfunction]
#[pyo3(signature = (
    vertices, faces, colors, mesh_ids, poses, instance_colors, counts, intrinsics, width, height,
    *, light, ambient, near, cull_backfaces, default_color, specular=None, shininess=None,
    num_threads=None
))]
#[allow(clippy::too_many_arguments)]
pub fn rasterize<'py>(
    py: Python<'py>,
    vertices: Vec<PyReadonlyArray2<'py, f64>>,
    faces: Vec<PyReadonlyArray2<'py, i64>>,
    colors: Vec<Option<PyReadonlyArray2<'py, f32>>>,
    mesh_ids: PyReadonlyArray1<'py, i64>,
    poses: PyReadonlyArray3<'py, f64>,
    instance_colors: PyReadonlyArray2<'py, f32>,
    counts: PyReadonlyArray1<'py, i64>,
    intrinsics: PyReadonlyArray3<'py, f64>,
    width: &Bound<'py, PyAny>,
    height: &Bound<'py, PyAny>,
    light: [f64; 3],
    ambient: &Bound<'py, PyAny>,
    near: &Bound<'py, PyAny>,
    cull_backfaces: bool,
    default_color: [f32; 3],
    specular: Option<&Bound<'py, PyAny>>,
    shininess: Option<&Bound<'py, PyAny>>,
    num_threads: Option<&Bound<'py, PyAny>>,
) -> PyResult<Rendered<'py>> {
    // checked as the vote's arguments are: PyO3 alone would take a bool as 1 or 1.0
    let width: usize = args::integer(width, "width")?;
    let height: usize = args::integer(height, "height")?;
    let ambient = args::real(ambient, "ambient")?;
    let near = args::real(near, "near")?;
    // None = the core's default: matte
    let matte = RenderParams::default();
    let specular = specular.map_or(Ok(matte.specular), |v| args::real(v, "specular"))?;
    let shininess = shininess.map_or(Ok(matte.shininess), |v| args::real(v, "shininess"))?;
    let num_threads = args::threads(num_threads)?;
    let n_meshes = vertices.len();
    if faces.len() != n_meshes || colors.len() != n_meshes {
        return Err(PyValueError::new_err(format!(
            "meshes: expected as many faces and colors as vertices ({n_meshes}), got {} and {}",
            faces.len(),
            colors.len()
        )));
    }
    let mut meshes = Vec::with_capacity(n_meshes);
    for m in 0..n_meshes {
        let vs = vertices[m].shape();
        if vs[1] != 3 {
            return Err(shape_err("vertices", format!("(V, 3) for mesh {m}"), vs));
        }
        let fs = faces[m].shape();
        if fs[1] != 3 {
            return Err(shape_err("faces", format!("(F, 3) for mesh {m}"), fs));
        }
        let c = match &colors[m] {
            Some(c) => {
                if c.shape() != vs {
                    return Err(shape_err(
                        "colors",
                        format!("{vs:?} for mesh {m}"),
                        c.shape(),
                    ));
                }
                Some(slice(c, "colors")?)
            }
            None => None,
        };
        meshes.push(Mesh {
            vertices: slice(&vertices[m], "vertices")?,
            faces: slice(&faces[m], "faces")?,
            colors: c,
        });
    }

    let n_inst = mesh_ids.shape()[0];
    if poses.shape() != [n_inst, 3, 4] {
        return Err(shape_err(
            "poses",
            format!("({n_inst}, 3, 4)"),
            poses.shape(),
        ));
    }
    if instance_colors.shape() != [n_inst, 3] {
        return Err(shape_err(
            "colors",
            format!("({n_inst}, 3) per instance"),
            instance_colors.shape(),
        ));
    }
    let ids = slice(&mesh_ids, "mesh_ids")?;
    let ps = slice(&poses, "poses")?;
    let ic = slice(&instance_colors, "colors")?;
    let mut instances = Vec::with_capacity(n_inst);
    for i in 0..n_inst {
        let mesh = usize::try_from(ids[i]).map_err(|_| {
            PyValueError::new_err(format!("mesh_ids: expected indices >= 0, got {}", ids[i]))
        })?;
        let p = &ps[12 * i..12 * i + 12];
        let c = [ic[3 * i], ic[3 * i + 1], ic[3 * i + 2]];
        instances.push(Instance {
            mesh,
            rotation: [p[0], p[1], p[2], p[4], p[5], p[6], p[8], p[9], p[10]],
            translation: [p[3], p[7], p[11]],
            color: if c.iter().any(|v| v.is_nan()) {
                None
            } else {
                Some(c)
            },
        });
    }

    let n = counts.shape()[0];
    if intrinsics.shape() != [n, 3, 3] {
        return Err(shape_err("K", format!("({n}, 3, 3)"), intrinsics.shape()));
    }
    let cs = slice(&counts, "counts")?;
    let ks = slice(&intrinsics, "K")?;
    let mut views = Vec::with_capacity(n);
    let mut start = 0usize;
    for v in 0..n {
        let c = usize::try_from(cs[v])
            .ok()
            .filter(|c| start + c <= n_inst)
            .ok_or_else(|| {
                PyValueError::new_err(format!(
                    "counts: expected counts >= 0 summing to {n_inst} instances, got {:?}",
                    cs
                ))
            })?;
        let mut k = [0.0; 9];
        k.copy_from_slice(&ks[9 * v..9 * v + 9]);
        views.push(View {
            intrinsics: k,
            instances: &instances[start..start + c],
        });
        start += c;
    }
    if start != n_inst {
        return Err(PyValueError::new_err(format!(
            "counts: expected counts summing to {n_inst} instances, got {start}"
        )));
    }

    let params = RenderParams {
        width,
        height,
        light,
        ambient,
        specular,
        shininess,
        near,
        cull_backfaces,
        default_color,
    };
    let fr = run_detached(py, num_threads, || render(&meshes, &views, &params))?;
    Ok((
        fr.rgb.into_pyarray(py).reshape([n, height, width, 3])?,
        fr.depth.into_pyarray(py).reshape([n, height, width])?,
        fr.instance.into_pyarray(py).reshape([n, height, width])?,
    ))
}
