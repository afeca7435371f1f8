//! Event file formats the core reads or writes: Prophesee EVT 2.0 payloads ([`evt2`]) and
//! `.npz` event archives ([`npz`]).

pub mod evt2;
pub mod npz;

pub use npz::write_npz;
