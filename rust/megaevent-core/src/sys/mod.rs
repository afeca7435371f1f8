//! What the kernels ask of the machine: the SIMD level, detected once ([`cpu`]), and the
//! operating-system hints and clocks (`os`).

pub mod cpu;
pub(crate) mod os;
