//! The renderer end to end: extents, analytic depth, occlusion, the near plane, culling, the
//! highlight, input errors, and the same frames on any number of threads.

use crate::alloc::try_zeroed;
use crate::render::error::RenderError;
use crate::render::render;
use crate::render::scene::{Instance, Mesh, RenderParams, View};

#[test]
fn an_impossible_allocation_is_an_error() {
    let e: RenderError = try_zeroed::<f32>(usize::MAX / 2, "width")
        .unwrap_err()
        .into();
    assert!(
        matches!(e, RenderError::OutOfMemory { arg: "width", .. }),
        "{e:?}"
    );
}

const EYE: [f64; 9] = [1.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0];
const K: [f64; 9] = [100.0, 0.0, 31.5, 0.0, 100.0, 23.5, 0.0, 0.0, 1.0];

fn params() -> RenderParams {
    RenderParams {
        width: 64,
        height: 48,
        ..Default::default()
    }
}

/// A square in the z = 0 plane, side 2s, centred on the origin.
fn square(s: f64) -> (Vec<f64>, Vec<i64>) {
    (
        vec![-s, -s, 0.0, s, -s, 0.0, s, s, 0.0, -s, s, 0.0],
        vec![0, 1, 2, 0, 2, 3],
    )
}

fn inst(mesh: usize, rotation: [f64; 9], t: [f64; 3]) -> Instance {
    Instance {
        mesh,
        rotation,
        translation: t,
        color: None,
    }
}

#[test]
fn fronto_parallel_plane_depth_and_extent() {
    let (v, f) = square(10.0);
    let m = [Mesh {
        vertices: &v,
        faces: &f,
        colors: None,
    }];
    let insts = [inst(0, EYE, [0.0, 0.0, 100.0])];
    let fr = render(
        &m,
        &[View {
            intrinsics: K,
            instances: &insts,
        }],
        &params(),
    )
    .unwrap();
    // projects to x in [21.5, 41.5], y in [13.5, 33.5]: columns 22..=41, rows 14..=33
    for i in 0..48 {
        for j in 0..64 {
            let o = i * 64 + j;
            let inside = (22..=41).contains(&j) && (14..=33).contains(&i);
            assert_eq!(fr.instance[o] == 1, inside, "pixel {i} {j}");
            if inside {
                assert!((fr.depth[o] - 100.0).abs() < 1e-4);
                // light from the camera hits the plane head-on: full intensity, grey 0.7
                assert_eq!(fr.rgb[3 * o], (0.7f32 as f64 * 255.0).round() as u8);
            } else {
                assert_eq!(fr.depth[o], 0.0);
            }
        }
    }
}

#[test]
fn slanted_plane_depth_is_analytic() {
    // rotate 40 degrees about y: the plane z = 100 + tan(40) * x (camera frame)
    let (c, s) = (40f64.to_radians().cos(), 40f64.to_radians().sin());
    let r = [c, 0.0, s, 0.0, 1.0, 0.0, -s, 0.0, c];
    let (v, f) = square(15.0);
    let m = [Mesh {
        vertices: &v,
        faces: &f,
        colors: None,
    }];
    let insts = [inst(0, r, [0.0, 0.0, 100.0])];
    let fr = render(
        &m,
        &[View {
            intrinsics: K,
            instances: &insts,
        }],
        &params(),
    )
    .unwrap();
    let mut n = 0;
    for i in 0..48 {
        for j in 0..64 {
            let o = i * 64 + j;
            if fr.instance[o] == 0 {
                continue;
            }
            n += 1;
            // ray (x', 1) * z with x' = (j - cx) / fx hits the plane n . X = d:
            // the plane's normal is R e_z = (s, 0, c), through (0, 0, 100)
            let xr = (j as f64 - 31.5) / 100.0;
            let yr = (i as f64 - 23.5) / 100.0;
            let z = 100.0 * c / (s * xr + c);
            assert!(
                (fr.depth[o] as f64 - z).abs() < 1e-3 * z,
                "{} vs {z}",
                fr.depth[o]
            );
            let _ = yr;
        }
    }
    assert!(n > 200);
}

#[test]
fn nearer_mesh_wins_in_any_order() {
    let (v, f) = square(10.0);
    let m = [Mesh {
        vertices: &v,
        faces: &f,
        colors: None,
    }];
    let a = [
        inst(0, EYE, [0.0, 0.0, 200.0]),
        inst(0, EYE, [5.0, 0.0, 100.0]),
    ];
    let b = [a[1], a[0]];
    let views = [
        View {
            intrinsics: K,
            instances: &a,
        },
        View {
            intrinsics: K,
            instances: &b,
        },
    ];
    let fr = render(&m, &views, &params()).unwrap();
    let hw = 64 * 48;
    let centre = 23 * 64 + 36; // x = 36 is inside both squares
    assert_eq!(fr.instance[centre], 2);
    assert_eq!(fr.instance[hw + centre], 1);
    assert!((fr.depth[centre] - 100.0).abs() < 1e-4);
    assert_eq!(fr.depth[..hw], fr.depth[hw..]);
}

#[test]
fn near_plane_drops_triangles_and_culling_is_optional() {
    let (v, f) = square(10.0);
    let m = [Mesh {
        vertices: &v,
        faces: &f,
        colors: None,
    }];
    let behind = [inst(0, EYE, [0.0, 0.0, 5.0])];
    let fr = render(
        &m,
        &[View {
            intrinsics: K,
            instances: &behind,
        }],
        &params(),
    )
    .unwrap();
    assert!(fr.instance.iter().all(|&i| i == 0));
    // the square's winding (x then y, normal +z) faces away from a camera at -z
    let front = [inst(0, EYE, [0.0, 0.0, 100.0])];
    let view = [View {
        intrinsics: K,
        instances: &front,
    }];
    let culled = RenderParams {
        cull_backfaces: true,
        ..params()
    };
    assert!(render(&m, &view, &culled)
        .unwrap()
        .instance
        .iter()
        .all(|&i| i == 0));
    assert!(render(&m, &view, &params()).unwrap().instance.contains(&1));
}

#[test]
fn bad_inputs_are_errors() {
    let (v, f) = square(1.0);
    let bad_faces = vec![0, 1, 7];
    let good = Mesh {
        vertices: &v,
        faces: &f,
        colors: None,
    };
    let insts = [inst(0, EYE, [0.0, 0.0, 100.0])];
    let view = [View {
        intrinsics: K,
        instances: &insts,
    }];
    let arg = |e: RenderError| match e {
        RenderError::Parameter { arg, .. } | RenderError::Shape { arg, .. } => arg,
        RenderError::OutOfMemory { .. } => "?",
    };
    let m = [Mesh {
        faces: &bad_faces,
        ..good
    }];
    assert_eq!(arg(render(&m, &view, &params()).unwrap_err()), "faces");
    let short = [0.5f32; 3];
    let m = [Mesh {
        colors: Some(&short),
        ..good
    }];
    assert_eq!(arg(render(&m, &view, &params()).unwrap_err()), "colors");
    let p = RenderParams {
        width: 0,
        ..params()
    };
    assert_eq!(arg(render(&[good], &view, &p).unwrap_err()), "width");
    let p = RenderParams {
        ambient: 2.0,
        ..params()
    };
    assert_eq!(arg(render(&[good], &view, &p).unwrap_err()), "ambient");
    for (specular, shininess, name) in [
        (-0.1, 32.0, "specular"),
        (1.5, 32.0, "specular"),
        (0.5, 0.0, "shininess"),
        (0.5, f64::NAN, "shininess"),
    ] {
        let p = RenderParams {
            specular,
            shininess,
            ..params()
        };
        assert_eq!(arg(render(&[good], &view, &p).unwrap_err()), name);
    }
    let far = [inst(3, EYE, [0.0, 0.0, 100.0])];
    let v2 = [View {
        intrinsics: K,
        instances: &far,
    }];
    assert_eq!(
        arg(render(&[good], &v2, &params()).unwrap_err()),
        "mesh_ids"
    );
    let mut k = K;
    k[8] = 2.0;
    let v3 = [View {
        intrinsics: k,
        instances: &insts,
    }];
    assert_eq!(arg(render(&[good], &v3, &params()).unwrap_err()), "K");
}

#[test]
fn same_result_on_one_or_many_threads() {
    let (v, f) = square(20.0);
    let cols: Vec<f32> = (0..12).map(|i| i as f32 / 12.0).collect();
    let m = [Mesh {
        vertices: &v,
        faces: &f,
        colors: Some(&cols),
    }];
    let (c, s) = (0.3f64.cos(), 0.3f64.sin());
    let r = [c, -s, 0.0, s * c, c * c, -s, s * s, s * c, c];
    let insts = [inst(0, r, [1.0, 2.0, 150.0])];
    let views = vec![
        View {
            intrinsics: K,
            instances: &insts,
        };
        3
    ];
    let one = rayon::ThreadPoolBuilder::new()
        .num_threads(1)
        .build()
        .unwrap()
        .install(|| render(&m, &views, &params()).unwrap());
    let many = rayon::ThreadPoolBuilder::new()
        .num_threads(4)
        .build()
        .unwrap()
        .install(|| render(&m, &views, &params()).unwrap());
    assert_eq!(one, many);
}

/// A plane facing the camera, lit from the camera: the highlight is brightest at the centre of
/// the image (where the normal halves light and view) and falls off, more sharply for a larger
/// exponent; with `specular = 0` the frame is Lambert's alone.
#[test]
fn the_highlight_peaks_where_the_normal_halves_light_and_view() {
    let (v, f) = square(40.0);
    let m = [Mesh {
        vertices: &v,
        faces: &f,
        colors: None,
    }];
    let insts = [inst(0, EYE, [0.0, 0.0, 100.0])];
    let views = [View {
        intrinsics: K,
        instances: &insts,
    }];
    let frame = |specular: f64, shininess: f64| {
        let p = RenderParams {
            specular,
            shininess,
            ..params()
        };
        render(&m, &views, &p).unwrap().rgb
    };
    let matte = frame(0.0, 4.0); // no highlight, whatever the exponent
    let lambert = RenderParams {
        specular: 0.0,
        ..params()
    };
    assert_eq!(matte, render(&m, &views, &lambert).unwrap().rgb);
    // pixel (row 23, col 31) is next to the principal point: the ray is nearly the normal
    let at = |rgb: &[u8], i: usize, j: usize| rgb[3 * (i * 64 + j)] as i32;
    let (soft, sharp) = (frame(0.2, 4.0), frame(0.2, 1024.0));
    let centre = at(&matte, 23, 31);
    assert!(
        at(&soft, 23, 31) > centre + 40,
        "{} vs {centre}",
        at(&soft, 23, 31)
    );
    assert!(at(&sharp, 23, 31) > centre + 40);
    // 30 pixels off the axis, the ray is 17 degrees from the normal: the sharp lobe is gone
    assert!(at(&soft, 23, 1) > at(&matte, 23, 1) + 20);
    assert!(at(&sharp, 23, 1) <= at(&matte, 23, 1) + 1);
    assert!(at(&soft, 23, 1) < at(&soft, 23, 31));
}
