//! `megaevent._core`: a thin pyo3 layer over `megaevent-core`. It converts types, releases the
//! GIL around every kernel and maps the core's error enum to Python exceptions; nothing else.

mod augment;
mod columns;
mod convert;
mod error;
mod evt2;
mod evt3;
mod frames;
mod i2e;
mod params;
mod search;
mod threads;

use pyo3::prelude::*;

/// The SIMD level the kernels run at (`scalar`, `avx2` or `avx512`), after `MEGAEVENT_SIMD`.
#[pyfunction]
fn simd_level() -> &'static str {
    megaevent_core::sys::cpu::level().name()
}

/// Why `MEGAEVENT_SIMD` was ignored, or None.
#[pyfunction]
fn simd_warning() -> Option<&'static str> {
    megaevent_core::sys::cpu::warning()
}

#[pymodule]
fn _core(m: &Bound<'_, PyModule>) -> PyResult<()> {
    m.add("__version__", env!("CARGO_PKG_VERSION"))?;
    m.add_function(wrap_pyfunction!(simd_level, m)?)?;
    m.add_function(wrap_pyfunction!(simd_warning, m)?)?;
    m.add("EventOutOfBoundsError", m.py().get_type::<error::EventOutOfBoundsError>())?;
    m.add_function(wrap_pyfunction!(frames::representations, m)?)?;
    m.add_function(wrap_pyfunction!(frames::representation_defaults, m)?)?;
    m.add_function(wrap_pyfunction!(frames::frame_layout, m)?)?;
    m.add_function(wrap_pyfunction!(frames::window_times, m)?)?;
    m.add_function(wrap_pyfunction!(frames::noise_presets, m)?)?;
    m.add_function(wrap_pyfunction!(i2e::i2e_defaults, m)?)?;
    m.add_function(wrap_pyfunction!(i2e::i2e_timing, m)?)?;
    m.add_function(wrap_pyfunction!(frames::window_table, m)?)?;
    m.add_function(wrap_pyfunction!(frames::render_frame, m)?)?;
    m.add_function(wrap_pyfunction!(frames::render_table, m)?)?;
    m.add_function(wrap_pyfunction!(frames::noise, m)?)?;
    m.add_function(wrap_pyfunction!(augment::augment_frames, m)?)?;
    m.add_function(wrap_pyfunction!(frames::first_unsorted, m)?)?;
    m.add_function(wrap_pyfunction!(frames::search_sorted, m)?)?;
    m.add_function(wrap_pyfunction!(i2e::i2e_kernel, m)?)?;
    m.add_function(wrap_pyfunction!(i2e::i2e_events, m)?)?;
    m.add_function(wrap_pyfunction!(i2e::i2e_frames, m)?)?;
    m.add_class::<evt2::Evt2Index>()?;
    m.add_function(wrap_pyfunction!(evt2::evt2_read, m)?)?;
    m.add_class::<evt3::Evt3Index>()?;
    m.add_function(wrap_pyfunction!(evt3::evt3_read, m)?)?;
    m.add_class::<convert::CancelFlag>()?;
    m.add_class::<convert::ConvertOptions>()?;
    m.add_function(wrap_pyfunction!(convert::convert_batch, m)?)?;
    m.add_function(wrap_pyfunction!(convert::convert_frames, m)?)?;
    m.add_function(wrap_pyfunction!(convert::convert_stages, m)?)?;
    m.add_function(wrap_pyfunction!(convert::temp_suffix, m)?)?;
    m.add_function(wrap_pyfunction!(convert::temp_stem, m)?)?;
    m.add_function(wrap_pyfunction!(convert::temp_path, m)?)?;
    m.add_function(wrap_pyfunction!(convert::decode_image, m)?)?;
    m.add_function(wrap_pyfunction!(convert::resize_image, m)?)?;
    m.add_function(wrap_pyfunction!(convert::encode_png, m)?)?;
    m.add_function(wrap_pyfunction!(convert::encode_jpeg, m)?)?;
    m.add_function(wrap_pyfunction!(search::inner_product_top_k, m)?)?;
    Ok(())
}
