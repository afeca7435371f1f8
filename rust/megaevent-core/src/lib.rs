//! megaevent-core: the pure-Rust kernels of megaevent.
//!
//! The folders are the layers, each using only those listed before it:
//! - [`sys`]: the SIMD level, detected once ([`sys::cpu::level`]; every SIMD kernel takes its
//!   path from it), and the operating-system hints;
//! - [`events`]: borrowed event columns and fixed windows;
//! - [`frames`]: counts, NumPy's percentile computed exactly, time surfaces and the rendering of
//!   every representation;
//! - [`formats`]: Prophesee EVT 2.0 payloads and `.npz` event archives; [`imaging`]: image files
//!   in and out;
//! - [`i2e`] (images to events), [`noise`] and [`augment`] for training, [`convert`] for whole
//!   datasets, [`search`] for exact top-k retrieval.
//!
//! No Python here: the `megaevent-py` crate only converts types.

pub mod error;
pub mod rng;
pub mod sys;

pub mod events;
pub mod frames;

pub mod formats;
pub mod imaging;

pub mod augment;
pub mod convert;
pub mod i2e;
pub mod noise;
pub mod search;

pub use error::{Error, Result};
pub use events::column::{Column, Dtype, Events, Sensor};
pub use events::window::{Window, WindowSpec};
pub use frames::render::{FrameBuf, FrameDtype, Representation};
