//! megaevent-core: the pure-Rust kernels of megaevent.
//!
//! Every SIMD kernel takes its path at run time from [`cpu::level`].
//!
//! Events in ([`column`]), fixed windows ([`window`]), per-pixel counts ([`counts`]), NumPy's
//! percentile computed exactly ([`percentile`]), Prophesee EVT 2.0 payloads ([`evt2`]), event frames ([`render`], [`batch`]) and
//! training noise ([`noise`]) and augmentation ([`augment`]), image files ([`imaging`]), dataset
//! conversion ([`convert`]) and exact top-k search ([`search`]). No Python here: the `megaevent-py`
//! crate only converts types.

pub mod augment;
pub mod batch;
pub mod column;
pub mod convert;
pub mod counts;
pub mod cpu;
pub mod error;
pub mod evt2;
mod filing;
pub mod i2e;
pub mod imaging;
mod keys;
pub mod noise;
mod paint;
pub mod percentile;
mod pool;
pub mod render;
pub mod rng;
pub mod search;
mod surfaces;
pub mod window;

pub use column::{Column, Dtype, Events, Sensor};
pub use error::{Error, Result};
pub use render::{FrameBuf, FrameDtype, Representation};
pub use window::{Window, WindowSpec};
