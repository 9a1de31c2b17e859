//! The plugin side, for plugins written in Rust: implement [`Plugin`] for a Backend and call
//! [`export_backend!`](crate::export_backend). Every entry point catches panics and turns
//! them into `ST_PANIC` with the panic's message, so a bug in the plugin never unwinds into
//! the host.

use std::ffi::c_char;
use std::panic::{AssertUnwindSafe, catch_unwind};

use softtrack_api::{Backend, BackendError, Command, JointSpec, Sample};

use crate::abi::{self, CreateArgs, Instance, Status, VTable};

/// What `create` is given, in Rust types.
#[derive(Clone, Debug)]
pub struct CreateRequest<'a> {
    /// The control loop's period, s.
    pub period_s: f64,
    /// The experiment's joints, 1 to 256, in the file's order: every sample and command of
    /// the instance has one entry per joint, in this order.
    pub joints: Vec<JointSpec>,
    /// The experiment's `backend.config` table as TOML text.
    pub config: &'a str,
}

/// A Backend that can be created from a [`CreateRequest`].
pub trait Plugin: Backend + Sized + 'static {
    /// `abi::FLAG_REAL_TIME`, `abi::FLAG_SERIAL`, or 0.
    const FLAGS: u32 = 0;
    /// The backend for a request, or why the plugin refuses it (shown as a config error).
    fn create(request: &CreateRequest<'_>) -> Result<Self, String>;
}

/// Export `$ty: Plugin` as this library's plugin.
#[macro_export]
macro_rules! export_backend {
    ($ty:ty) => {
        #[unsafe(no_mangle)]
        pub extern "C" fn softtrack_backend_v2() -> *const $crate::abi::VTable {
            static VTABLE: $crate::abi::VTable = $crate::export::vtable::<$ty>();
            &VTABLE
        }
    };
}

/// An instance: the backend, the message of its last failed call, and the sample and command
/// it hands the backend (made once, so that a call does not allocate).
struct Guest<P> {
    backend: P,
    last_error: String,
    sample: Sample,
    command: Command,
}

/// The vtable of `P`.
pub const fn vtable<P: Plugin>() -> VTable {
    VTable {
        abi_version: abi::ABI_VERSION,
        struct_size: std::mem::size_of::<VTable>() as u32,
        flags: P::FLAGS,
        create: create::<P>,
        reset: reset::<P>,
        read: read::<P>,
        write: write::<P>,
        safe_stop: safe_stop::<P>,
        last_error: last_error::<P>,
        destroy: destroy::<P>,
    }
}

fn panic_message(payload: Box<dyn std::any::Any + Send>) -> String {
    payload
        .downcast_ref::<&str>()
        .map(|s| s.to_string())
        .or_else(|| payload.downcast_ref::<String>().cloned())
        .unwrap_or_else(|| "unknown panic".into())
}

fn status_of(e: &BackendError) -> Status {
    match e {
        BackendError::Sensor(_) => abi::ST_SENSOR,
        BackendError::Actuator(_) => abi::ST_ACTUATOR,
        BackendError::NotReady(_) => abi::ST_NOT_READY,
        _ => abi::ST_ERROR,
    }
}

/// Copy `message` into a C buffer of `len` bytes, cut and NUL-terminated; its full length.
///
/// # Safety
/// `buf` is null or valid for `len` bytes.
unsafe fn copy_out(message: &str, buf: *mut c_char, len: usize) -> usize {
    if !buf.is_null() && len > 0 {
        let n = message.len().min(len - 1);
        // SAFETY: n < len bytes fit, and the message does not overlap a host buffer.
        unsafe {
            std::ptr::copy_nonoverlapping(message.as_ptr(), buf.cast::<u8>(), n);
            *buf.add(n) = 0;
        }
    }
    message.len()
}

/// Run `f` on the instance, catching panics; the status of the result.
///
/// # Safety
/// `this` is an instance this plugin created and has not destroyed.
unsafe fn call<P: Plugin>(
    this: *mut Instance,
    f: impl FnOnce(&mut P, &mut Sample, &mut Command) -> Result<(), BackendError>,
) -> Status {
    // SAFETY: by the caller's contract, and the host calls one instance at a time.
    let guest = unsafe { &mut *this.cast::<Guest<P>>() };
    match catch_unwind(AssertUnwindSafe(|| f(&mut guest.backend, &mut guest.sample, &mut guest.command))) {
        Ok(Ok(())) => abi::ST_OK,
        Ok(Err(e)) => {
            let status = status_of(&e);
            guest.last_error = e.to_string();
            status
        }
        Err(payload) => {
            guest.last_error = panic_message(payload);
            abi::ST_PANIC
        }
    }
}

unsafe extern "C" fn create<P: Plugin>(
    args: *const CreateArgs,
    out: *mut *mut Instance,
    error: *mut c_char,
    error_len: usize,
) -> Status {
    let made = catch_unwind(|| {
        // SAFETY: the host passes a valid CreateArgs whose config lives through the call.
        let args = unsafe { &*args };
        if (args.struct_size as usize) < std::mem::size_of::<CreateArgs>() {
            return Err((abi::ST_ERROR, format!("create arguments of {} bytes are too short", args.struct_size)));
        }
        // SAFETY: config points at config_len bytes, by the ABI.
        let bytes = unsafe { std::slice::from_raw_parts(args.config, args.config_len) };
        let config = std::str::from_utf8(bytes).map_err(|e| (abi::ST_ERROR, format!("config is not UTF-8: {e}")))?;
        if args.joint_count == 0 || args.joint_count > abi::MAX_JOINTS || args.joints.is_null() {
            return Err((abi::ST_ERROR, format!("{} joints: expected 1 to {}", args.joint_count, abi::MAX_JOINTS)));
        }
        // SAFETY: joints points at joint_count joints, each name NUL-terminated, by the ABI.
        let joints = unsafe { std::slice::from_raw_parts(args.joints, args.joint_count as usize) }
            .iter()
            .map(|j| {
                // SAFETY: as above.
                let name = unsafe { std::ffi::CStr::from_ptr(j.name) }.to_str();
                let name = name.map_err(|e| (abi::ST_ERROR, format!("a joint's name is not UTF-8: {e}")))?;
                Ok(JointSpec { name: name.into(), model: j.model })
            })
            .collect::<Result<Vec<_>, _>>()?;
        let request = CreateRequest { period_s: args.period_s, joints, config };
        let n = request.joints.len();
        P::create(&request).map(|backend| (backend, n)).map_err(|e| (abi::ST_ERROR, e))
    });
    let result = made.unwrap_or_else(|payload| Err((abi::ST_PANIC, panic_message(payload))));
    match result {
        Ok((backend, n)) => {
            let guest = Box::new(Guest {
                backend,
                last_error: String::new(),
                sample: Sample::new(n),
                command: Command::safe(n),
            });
            // SAFETY: `out` is valid for one write, by the ABI.
            unsafe { *out = Box::into_raw(guest).cast::<Instance>() };
            abi::ST_OK
        }
        Err((status, message)) => {
            // SAFETY: error is valid for error_len bytes, by the ABI.
            unsafe { copy_out(&message, error, error_len) };
            status
        }
    }
}

unsafe extern "C" fn reset<P: Plugin>(this: *mut Instance, initial: *const f64, seed: u64) -> Status {
    // SAFETY: a live instance; initial points at one double per joint, by the ABI, which is
    // the length of the instance's command.
    unsafe {
        call::<P>(this, |b, _, command| {
            let initial = std::slice::from_raw_parts(initial, command.pwm_percent.len());
            b.reset(initial, seed)
        })
    }
}

unsafe extern "C" fn read<P: Plugin>(this: *mut Instance, out: *mut abi::Sample) -> Status {
    // SAFETY: a live instance, and `out` is valid for one write, by the ABI.
    unsafe {
        call::<P>(this, |b, s, _| {
            b.read(s)?;
            let joint = |j: softtrack_api::JointSample| abi::JointSample {
                angle: j.angle,
                velocity: j.velocity.unwrap_or(0.0),
                true_angle: j.true_angle.unwrap_or(0.0),
                true_velocity: j.true_velocity.unwrap_or(0.0),
                flags: [
                    (j.velocity.is_some(), abi::HAS_VELOCITY),
                    (j.true_angle.is_some(), abi::HAS_TRUE_ANGLE),
                    (j.true_velocity.is_some(), abi::HAS_TRUE_VELOCITY),
                ]
                .iter()
                .filter(|(has, _)| *has)
                .fold(0, |flags, (_, bit)| flags | bit),
            };
            let out = &mut *out;
            if out.joint_count as usize != s.joints.len() || out.joints.is_null() {
                return Err(BackendError::Sensor(format!(
                    "read was given {} joints, create {}",
                    out.joint_count,
                    s.joints.len()
                )));
            }
            // SAFETY: the host's array holds joint_count samples, by the ABI.
            let joints = std::slice::from_raw_parts_mut(out.joints, s.joints.len());
            for (to, from) in joints.iter_mut().zip(&s.joints) {
                *to = joint(*from);
            }
            out.time_s = s.time_s;
            out.missed = s.missed;
            Ok(())
        })
    }
}

unsafe extern "C" fn write<P: Plugin>(this: *mut Instance, pwm: *const f64) -> Status {
    // SAFETY: a live instance; pwm points at one double per joint, by the ABI.
    unsafe {
        call::<P>(this, |b, _, command| {
            let pwm = std::slice::from_raw_parts(pwm, command.pwm_percent.len());
            command.pwm_percent.copy_from_slice(pwm);
            b.write(command)
        })
    }
}

unsafe extern "C" fn safe_stop<P: Plugin>(this: *mut Instance) -> Status {
    // SAFETY: a live instance, by the ABI.
    unsafe { call::<P>(this, |b, _, _| b.safe_stop()) }
}

unsafe extern "C" fn last_error<P: Plugin>(this: *const Instance, buf: *mut c_char, len: usize) -> usize {
    // SAFETY: a live instance; buf is valid for len bytes, by the ABI.
    unsafe {
        let guest = &*this.cast::<Guest<P>>();
        copy_out(&guest.last_error, buf, len)
    }
}

unsafe extern "C" fn destroy<P: Plugin>(this: *mut Instance) {
    // Dropping a backend that panics in Drop must not unwind into the host either.
    let _ = catch_unwind(AssertUnwindSafe(|| {
        // SAFETY: created by Box::into_raw in create, destroyed once, by the ABI.
        drop(unsafe { Box::from_raw(this.cast::<Guest<P>>()) });
    }));
}
