//! What the renderer draws and returns: meshes as flat slices, instances placed in views, the
//! settings shared by a call, the frames, and the size limits.

/// A triangle mesh as flat slices: `vertices` (V * 3, x y z), `faces` (F * 3 vertex indices),
/// optional `colors` (V * 3, RGB in [0, 1]).
#[derive(Clone, Copy, Debug)]
pub struct Mesh<'a> {
    pub vertices: &'a [f64],
    pub faces: &'a [i64],
    pub colors: Option<&'a [f32]>,
}

/// One mesh placed in a view: `rotation` row-major 3x3 and `translation`, model to camera.
/// `color` overrides the mesh's vertex colours.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Instance {
    pub mesh: usize,
    pub rotation: [f64; 9],
    pub translation: [f64; 3],
    pub color: Option<[f32; 3]>,
}

/// One image to render: row-major intrinsics and the instances in it.
#[derive(Clone, Copy, Debug)]
pub struct View<'a> {
    pub intrinsics: [f64; 9],
    pub instances: &'a [Instance],
}

/// Settings shared by every image of a call.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct RenderParams {
    pub width: usize,
    pub height: usize,
    /// Direction towards the light, camera frame (need not be normalised).
    pub light: [f64; 3],
    /// Ambient fraction in [0, 1].
    pub ambient: f64,
    /// Strength of a white Blinn-Phong highlight in [0, 1] (0 = matte, Lambert alone).
    pub specular: f64,
    /// Blinn-Phong exponent (> 0): larger is a smaller, sharper highlight.
    pub shininess: f64,
    /// Triangles with a vertex at camera z < near are dropped.
    pub near: f64,
    pub cull_backfaces: bool,
    /// Colour of meshes without vertex colours and without an instance colour.
    pub default_color: [f32; 3],
}

impl Default for RenderParams {
    fn default() -> Self {
        RenderParams {
            width: 640,
            height: 480,
            light: [0.0, 0.0, -1.0],
            ambient: 0.3,
            specular: 0.0,
            shininess: 32.0,
            near: 10.0,
            cull_backfaces: false,
            default_color: [0.7, 0.7, 0.7],
        }
    }
}

/// The rendered images, `n` of them, each `height x width`, concatenated.
#[derive(Clone, Debug, PartialEq)]
pub struct Frames {
    pub n: usize,
    pub width: usize,
    pub height: usize,
    /// n * H * W * 3
    pub rgb: Vec<u8>,
    /// n * H * W, camera z, 0 = background
    pub depth: Vec<f32>,
    /// n * H * W, 0 = background, k + 1 for instance k of the view
    pub instance: Vec<i32>,
}

/// Largest width or height accepted.
pub const MAX_SIZE: usize = 1 << 14;
/// Largest total output (RGB + depth + instance) one call may allocate.
#[cfg(target_pointer_width = "64")]
pub const MAX_OUTPUT_BYTES: usize = 1 << 36;
/// Largest total output (RGB + depth + instance) one call may allocate.
#[cfg(not(target_pointer_width = "64"))]
pub const MAX_OUTPUT_BYTES: usize = isize::MAX as usize;
