//! The C types of `include/softtrack_plugin.h`, field for field.

use std::ffi::c_char;

/// The ABI's major version. It is in the entry symbol's name too, so a library built for
/// another major version has no symbol this host would call.
pub const ABI_VERSION: u32 = 1;
/// `softtrack_backend_v1`, NUL-terminated.
pub const ENTRY_SYMBOL: &[u8] = b"softtrack_backend_v1\0";

/// What a call returns.
pub type Status = i32;
pub const ST_OK: Status = 0;
pub const ST_SENSOR: Status = 1;
pub const ST_ACTUATOR: Status = 2;
pub const ST_NOT_READY: Status = 3;
pub const ST_ERROR: Status = 4;
pub const ST_PANIC: Status = 5;

/// Paced by hardware: one instance per run, trials one after the other.
pub const FLAG_REAL_TIME: u32 = 1;
/// Instances must not run at the same time.
pub const FLAG_SERIAL: u32 = 2;

#[repr(C)]
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct JointModel {
    pub gamma0: f64,
    pub gamma1: f64,
    pub gamma2: f64,
    pub min_rad: f64,
    pub max_rad: f64,
}

#[repr(C)]
#[derive(Clone, Copy, Debug)]
pub struct CreateArgs {
    pub struct_size: u32,
    pub period_s: f64,
    pub joints: [JointModel; 2],
    /// The experiment's `backend.config` table as TOML text.
    pub config: *const u8,
    pub config_len: usize,
}

pub const HAS_VELOCITY: u32 = 1;
pub const HAS_TRUE_ANGLE: u32 = 2;
pub const HAS_TRUE_VELOCITY: u32 = 4;

#[repr(C)]
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct JointSample {
    pub angle: f64,
    pub velocity: f64,
    pub true_angle: f64,
    pub true_velocity: f64,
    pub flags: u32,
}

#[repr(C)]
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct Sample {
    pub time_s: f64,
    pub joints: [JointSample; 2],
    pub missed: u32,
}

/// An instance, opaque to the host.
#[repr(C)]
pub struct Instance {
    _private: [u8; 0],
}

/// The first two fields of every version's vtable: all the host reads before it has
/// checked them.
#[repr(C)]
#[derive(Clone, Copy, Debug)]
pub struct VTableHeader {
    pub abi_version: u32,
    pub struct_size: u32,
}

#[repr(C)]
pub struct VTable {
    pub abi_version: u32,
    pub struct_size: u32,
    pub flags: u32,
    pub create: unsafe extern "C" fn(*const CreateArgs, *mut *mut Instance, *mut c_char, usize) -> Status,
    pub reset: unsafe extern "C" fn(*mut Instance, *const f64, u64) -> Status,
    pub read: unsafe extern "C" fn(*mut Instance, *mut Sample) -> Status,
    pub write: unsafe extern "C" fn(*mut Instance, *const f64) -> Status,
    pub safe_stop: unsafe extern "C" fn(*mut Instance) -> Status,
    pub last_error: unsafe extern "C" fn(*const Instance, *mut c_char, usize) -> usize,
    pub destroy: unsafe extern "C" fn(*mut Instance),
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The layouts the C header gives on every 64-bit target this runs on: three u32, then
    /// seven function pointers from the next 8-byte boundary.
    #[test]
    fn layouts_match_the_c_header() {
        assert_eq!(std::mem::size_of::<VTable>(), 16 + 7 * 8);
        assert_eq!(std::mem::size_of::<JointSample>(), 40);
        assert_eq!(std::mem::size_of::<Sample>(), 8 + 2 * 40 + 8);
        assert_eq!(std::mem::size_of::<CreateArgs>(), 8 + 8 + 2 * 40 + 8 + 8);
    }
}
