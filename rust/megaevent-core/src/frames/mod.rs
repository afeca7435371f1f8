//! Events to frames: the representations and their rendering ([`render`], [`batch`] for many
//! windows), per-pixel counts ([`counts`]) over precomputed keys, NumPy's percentile computed
//! exactly ([`percentile`]), the time surfaces and voxel grids, and the painting of counts
//! into pixels. Filing and buffer pools are the scatter's plumbing.

pub mod batch;
pub mod counts;
mod filing;
mod keys;
mod paint;
pub mod percentile;
mod pool;
pub mod render;
mod surfaces;
