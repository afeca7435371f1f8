//! One error enum for the whole core; the binding maps each variant to a Python exception.

/// Result alias used across the core crate.
pub type Result<T> = std::result::Result<T, Error>;

#[derive(Debug, thiserror::Error)]
pub enum Error {
    /// A sensor or image with a zero dimension.
    #[error("sensor size must be positive, got {width} x {height}")]
    EmptySensor { width: usize, height: usize },

    /// An event whose pixel is not on the sensor.
    #[error("event {index} at x={x}, y={y} lies outside the {width} x {height} sensor")]
    OutOfBounds { index: usize, x: i64, y: i64, width: usize, height: usize },

    /// Timestamps that go backwards where the operation needs them sorted.
    #[error("timestamps must be sorted: t[{index}] = {t} comes after t[{prev_index}] = {prev}")]
    Unsorted { index: usize, t: i64, prev_index: usize, prev: i64 },

    /// Columns or buffers whose lengths do not agree.
    #[error("length mismatch: {0}")]
    Length(String),

    /// A field stored with a type the kernel cannot read.
    #[error("field '{field}' has unsupported dtype {dtype}")]
    Dtype { field: String, dtype: String },

    /// Any other argument out of its documented range.
    #[error("{0}")]
    Invalid(String),

    /// A buffer too large to allocate (its size overflows, or the allocator refuses it).
    #[error("{0}")]
    Memory(String),

    /// A file that could not be read or written, or whose content is malformed.
    #[error("{path}: {message}")]
    File { path: String, message: String },
}

impl Error {
    pub fn invalid(msg: impl Into<String>) -> Self {
        Error::Invalid(msg.into())
    }
}
