//! Event file formats the core reads or writes: Prophesee EVT 2.0 and 3.0 payloads ([`evt2`],
//! [`evt3`]) and `.npz` event archives ([`npz`]).

pub mod evt2;
pub mod evt3;
pub mod npz;
pub mod ranged;

pub use npz::write_npz;
