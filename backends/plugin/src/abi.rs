//! The C types of `include/softtrack_plugin.h` (ABI 2), field for field, and in [`v1`] those
//! of the frozen `include/softtrack_plugin_v1.h`, which the host still loads.

use std::ffi::c_char;

/// The ABI's major version. It is in the entry symbol's name too, so a library built for
/// another major version has no symbol this host would call.
pub const ABI_VERSION: u32 = 2;
/// `softtrack_backend_v2`, NUL-terminated.
pub const ENTRY_SYMBOL: &[u8] = b"softtrack_backend_v2\0";
/// The most joints `create` is given (the experiment format's own limit).
pub const MAX_JOINTS: u32 = 256;

/// What a call returns.
pub type Status = i32;
/// The call succeeded.
pub const ST_OK: Status = 0;
/// The sensor stream failed: the trial aborts in the safe state.
pub const ST_SENSOR: Status = 1;
/// A command could not be delivered.
pub const ST_ACTUATOR: Status = 2;
/// The backend cannot start a trial now (on a rig this stops the run).
pub const ST_NOT_READY: Status = 3;
/// Anything else; from `create`, a configuration the plugin refuses.
pub const ST_ERROR: Status = 4;
/// The plugin caught a panic or an exception of its own.
pub const ST_PANIC: Status = 5;

/// Paced by hardware: one instance per run, trials one after the other.
pub const FLAG_REAL_TIME: u32 = 1;
/// Instances must not run at the same time.
pub const FLAG_SERIAL: u32 = 2;

/// What the host knows of a joint: G(s) = gamma0 / (s² + gamma1 s + gamma2), and its range;
/// the contract's own type, `#[repr(C)]`, five doubles in the header's order.
pub use softtrack_api::JointModel;

/// A joint of the experiment, as `create` is given it.
#[repr(C)]
#[derive(Clone, Copy, Debug)]
pub struct Joint {
    /// NUL-terminated: a letter, then ASCII letters, digits or `_`, at most 63.
    pub name: *const c_char,
    /// Its model and range.
    pub model: JointModel,
}

/// What `create` is given. Every pointer in it is the host's and valid only during the call.
#[repr(C)]
#[derive(Clone, Copy, Debug)]
pub struct CreateArgs {
    /// `size_of::<CreateArgs>()`, so that a later version can add fields at the end.
    pub struct_size: u32,
    /// 1 to [`MAX_JOINTS`]: the length of `joints` and of every array after `create`.
    pub joint_count: u32,
    /// The control loop's period, s.
    pub period_s: f64,
    /// `joint_count` joints, in the experiment file's order.
    pub joints: *const Joint,
    /// The experiment's `backend.config` table as TOML text (UTF-8, not NUL-terminated).
    pub config: *const u8,
    /// Its length in bytes.
    pub config_len: usize,
}

/// [`JointSample::velocity`] holds a value.
pub const HAS_VELOCITY: u32 = 1;
/// [`JointSample::true_angle`] holds a value.
pub const HAS_TRUE_ANGLE: u32 = 2;
/// [`JointSample::true_velocity`] holds a value.
pub const HAS_TRUE_VELOCITY: u32 = 4;

/// One joint at one instant.
#[repr(C)]
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct JointSample {
    /// The measured angle, rad.
    pub angle: f64,
    /// The measured angular velocity, rad/s, where `flags` has [`HAS_VELOCITY`].
    pub velocity: f64,
    /// The true angle, rad, where `flags` has [`HAS_TRUE_ANGLE`].
    pub true_angle: f64,
    /// The true angular velocity, rad/s, where `flags` has [`HAS_TRUE_VELOCITY`].
    pub true_velocity: f64,
    /// Which of the optional fields hold values (`HAS_*`).
    pub flags: u32,
}

/// What `read` fills in: the time, the count skipped, and the host's joint array.
#[repr(C)]
#[derive(Debug)]
pub struct Sample {
    /// Time since the trial started on the backend's clock, s.
    pub time_s: f64,
    /// Samples skipped since the last read (a real-time backend whose host fell behind).
    pub missed: u32,
    /// Set by the host: the count `create` was given.
    pub joint_count: u32,
    /// The host's array of `joint_count`, for the plugin to fill.
    pub joints: *mut JointSample,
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
    /// [`ABI_VERSION`] of the library.
    pub abi_version: u32,
    /// `size_of::<VTable>()` of the library.
    pub struct_size: u32,
}

/// What the entry symbol returns: the plugin's functions. Every call but `last_error` and
/// `destroy` returns a status the host checks. The versions differ only in what `create` and
/// `read` are given: [`VTable`] is ABI 2's, [`v1::VTable`] ABI 1's.
#[repr(C)]
pub struct VTableOf<Args, Sample> {
    /// The ABI's version.
    pub abi_version: u32,
    /// `size_of::<VTable>()`.
    pub struct_size: u32,
    /// [`FLAG_REAL_TIME`], [`FLAG_SERIAL`], or 0.
    pub flags: u32,
    /// Make an instance from the arguments into `*out`; on failure, the reason into the
    /// error buffer (NUL-terminated, at most its length).
    pub create: unsafe extern "C" fn(*const Args, *mut *mut Instance, *mut c_char, usize) -> Status,
    /// Start a trial from the initial angles, rad, one per joint, with a seed for any noise.
    pub reset: unsafe extern "C" fn(*mut Instance, *const f64, u64) -> Status,
    /// The next sample, waiting for it on a real-time backend.
    pub read: unsafe extern "C" fn(*mut Instance, *mut Sample) -> Status,
    /// Send the inputs, PWM percent, one per joint.
    pub write: unsafe extern "C" fn(*mut Instance, *const f64) -> Status,
    /// Pumps at 0 % and valves vented, now.
    pub safe_stop: unsafe extern "C" fn(*mut Instance) -> Status,
    /// Copy the last failed call's message, NUL-terminated and cut to the buffer's length,
    /// into the buffer; the message's full length in bytes.
    pub last_error: unsafe extern "C" fn(*const Instance, *mut c_char, usize) -> usize,
    /// Free the instance; the host never uses it again.
    pub destroy: unsafe extern "C" fn(*mut Instance),
}

/// ABI 2's vtable.
pub type VTable = VTableOf<CreateArgs, Sample>;

impl<A, S> std::fmt::Debug for VTableOf<A, S> {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("VTable").field("abi_version", &self.abi_version).field("flags", &self.flags).finish()
    }
}

/// ABI 1, frozen: two joints, `[AB/AD, F/E]`, and no names. Only what differs from ABI 2.
pub mod v1 {
    use super::{JointModel, JointSample};

    /// The major version.
    pub const ABI_VERSION: u32 = 1;
    /// `softtrack_backend_v1`, NUL-terminated.
    pub const ENTRY_SYMBOL: &[u8] = b"softtrack_backend_v1\0";

    /// What `create` is given.
    #[repr(C)]
    #[derive(Clone, Copy, Debug)]
    pub struct CreateArgs {
        /// `size_of::<CreateArgs>()`.
        pub struct_size: u32,
        /// The control loop's period, s.
        pub period_s: f64,
        /// `[AB/AD, F/E]`.
        pub joints: [JointModel; 2],
        /// The experiment's `backend.config` table as TOML text (UTF-8, not NUL-terminated).
        pub config: *const u8,
        /// Its length in bytes.
        pub config_len: usize,
    }

    /// What `read` fills in.
    #[repr(C)]
    #[derive(Clone, Copy, Debug, Default, PartialEq)]
    pub struct Sample {
        /// Time since the trial started on the backend's clock, s.
        pub time_s: f64,
        /// `[AB/AD, F/E]`.
        pub joints: [JointSample; 2],
        /// Samples skipped since the last read.
        pub missed: u32,
    }

    /// ABI 1's vtable: ABI 2's, with these argument types.
    pub type VTable = super::VTableOf<CreateArgs, Sample>;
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
        assert_eq!(std::mem::size_of::<Joint>(), 8 + 40);
        assert_eq!(std::mem::size_of::<Sample>(), 8 + 4 + 4 + 8);
        assert_eq!(std::mem::size_of::<CreateArgs>(), 4 + 4 + 8 + 8 + 8 + 8);
        assert_eq!(std::mem::size_of::<v1::VTable>(), 16 + 7 * 8);
        assert_eq!(std::mem::size_of::<v1::Sample>(), 8 + 2 * 40 + 8);
        assert_eq!(std::mem::size_of::<v1::CreateArgs>(), 8 + 8 + 2 * 40 + 8 + 8);
    }
}
