//! The RTDE (Real-Time Data Exchange) protocol, version 2, as plain codecs with no I/O:
//!
//! * [`package`]: the package header, every package type in both directions, and a
//!   fixed-buffer stream framer;
//! * [`types`]: the variable types (`BOOL` … `VECTOR6UINT32`) and values;
//! * [`recipe`]: recipe answers (including `NOT_FOUND` / `IN_USE`) and data-package layout.

pub mod package;
pub mod recipe;
pub mod types;
