//! Keypoint distance-field (KDF) voting, the core of KDFNet, in pure Rust.
//!
//! A KDF stores, for every pixel, its 2D distance to a projected keypoint. Every pixel of the
//! object mask is then a circle (centre = pixel, radius = distance) that passes through the
//! keypoint; [`vote::vote`] finds the point most circles agree on with a RANSAC vote over circle
//! intersections (KDFNet, Sec. III-B).
//!
//! Pixel coordinates are (x, y) = (column, row): the centre of pixel `[row i, col j]` is `(j, i)`.
//! This crate has no Python dependency; `kdfvote-py` wraps it.
//!
//! Modules in layers, each using only the ones below it (`tests/module_graph.rs` checks it):
//! - leaves: [`alloc`] (fallible buffers), [`error`], [`rng`], [`circle`], [`input`] (what the
//!   votes take and give, field checks, object pixels);
//! - [`kernel`]: the f32 inlier-count SIMD kernel over a checked, padded voter layout;
//! - [`voters`], [`hypotheses`]: voters and their layout; circle-pair hypotheses in SIMD lanes;
//! - [`score`], `ties`, [`winner`]: counts per hypothesis, exact f64 tie-breaks, the winner's
//!   rule;
//! - [`preemptive`], [`refine`]: the preemptive schedule; Gauss-Newton refinement and covariance;
//! - [`parallel`], [`vote`], [`direction`]: fork-safe pools and the two votes' entry points;
//! - [`render`]: the mesh rasterizer, its own tree with its own error type; of the rest it uses
//!   only [`alloc`].
//!
//! Every `unsafe` block is either a call of a `#[target_feature]` function right after the
//! run-time check of that feature, or a SIMD load or store whose bounds a type invariant or an
//! assert guarantees; its `SAFETY:` comment says which (clippy refuses one without).

#![deny(unsafe_op_in_unsafe_fn, clippy::undocumented_unsafe_blocks)]

pub mod alloc;
pub mod circle;
pub mod direction;
pub mod error;
pub mod hypotheses;
pub mod input;
pub mod kernel;
pub mod parallel;
pub mod preemptive;
pub mod refine;
pub mod render;
pub mod rng;
pub mod score;
mod ties;
pub mod vote;
pub mod voters;
pub mod winner;

pub use error::VoteError;
pub use input::{FieldShape, KeypointVote};
pub use vote::{vote, Strategy, VoteParams};

/// A 2D point (x, y) in pixels.
pub type Point = [f64; 2];
