//! The host side: load a plugin library, check it before calling anything, and drive its
//! instances through the Backend trait with every status checked.

use std::ffi::c_char;
use std::path::{Path, PathBuf};
use std::ptr::NonNull;

use softtrack_api::{Backend, BackendError, Command, JointSample, JointSpec, Sample};

use crate::abi::{self, CreateArgs, Instance, VTable, VTableHeader};

/// Why a library is not a plugin this host can use. Each names the file.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
#[allow(missing_docs)] // Each variant's message says what it is; `path` is the library's.
pub enum LoadError {
    #[error("{path}: no such file")]
    Missing { path: String },
    #[error("{path}: not a loadable library: {reason}")]
    NotALibrary { path: String, reason: String },
    #[error("{path}: no symbol softtrack_backend_v1: not a softtrack plugin")]
    MissingSymbol { path: String },
    #[error("{path}: built for plugin ABI version {found}, this softtrack speaks version {expected}")]
    Version { path: String, found: u32, expected: u32 },
    #[error(
        "{path}: its vtable is {found} bytes, ABI version {version} has {expected}: built against another softtrack_plugin.h"
    )]
    StructSize { path: String, found: u32, expected: u32, version: u32 },
    #[error("{path}: softtrack_backend_v1 returned a null vtable")]
    NullVTable { path: String },
}

/// A loaded, checked plugin library. Libraries are never unloaded: an instance, a thread
/// or a pointer the plugin handed out may outlive any point the host could pick.
#[derive(Clone, Copy, Debug)]
pub struct Library {
    vtable: &'static VTable,
    path: &'static Path,
}

impl PartialEq for Library {
    fn eq(&self, other: &Self) -> bool {
        std::ptr::eq(self.vtable, other.vtable)
    }
}

impl std::fmt::Debug for VTable {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("VTable").field("abi_version", &self.abi_version).field("flags", &self.flags).finish()
    }
}

impl Library {
    /// Load the library at `path`, relative to the working directory if it is relative.
    pub fn load(path: &Path) -> Result<Library, LoadError> {
        let shown = path.display().to_string();
        if !path.exists() {
            return Err(LoadError::Missing { path: shown });
        }
        // The dynamic loader searches LD_LIBRARY_PATH and the system's folders for a name
        // without a `/`, so `libmy_plugin.so` could load some other file than the one just
        // checked. An absolute path is opened as it is.
        let absolute = std::path::absolute(path).map_err(|e| LoadError::NotALibrary {
            path: shown.clone(),
            reason: format!("cannot make the path absolute: {e}"),
        })?;
        // SAFETY: loading runs the library's initialisers; that is the trust a user gives a
        // plugin by naming it, as with any shared library.
        let lib = unsafe { libloading::Library::new(&absolute) }
            .map_err(|e| LoadError::NotALibrary { path: shown.clone(), reason: e.to_string() })?;
        let lib: &'static libloading::Library = Box::leak(Box::new(lib));
        // SAFETY: the symbol's type is the ABI's; a library that exports the name with
        // another type breaks the ABI, which no check can see.
        let entry = unsafe { lib.get::<unsafe extern "C" fn() -> *const VTable>(abi::ENTRY_SYMBOL) };
        let Ok(entry) = entry else {
            // Say which version it was built for, if it is a softtrack plugin at all.
            for found in (0..16).filter(|&v| v != abi::ABI_VERSION) {
                let name = format!("softtrack_backend_v{found}\0");
                // SAFETY: only looked up, never called.
                if unsafe { lib.get::<unsafe extern "C" fn()>(name.as_bytes()) }.is_ok() {
                    return Err(LoadError::Version { path: shown, found, expected: abi::ABI_VERSION });
                }
            }
            return Err(LoadError::MissingSymbol { path: shown });
        };
        // SAFETY: the entry point takes nothing and returns a pointer to a static.
        let raw = unsafe { entry() };
        if raw.is_null() {
            return Err(LoadError::NullVTable { path: shown });
        }
        // Only the header is read until it has been checked.
        // SAFETY: every version's vtable starts with this header.
        let header = unsafe { *(raw as *const VTableHeader) };
        if header.abi_version != abi::ABI_VERSION {
            return Err(LoadError::Version { path: shown, found: header.abi_version, expected: abi::ABI_VERSION });
        }
        let expected = std::mem::size_of::<VTable>() as u32;
        if header.struct_size != expected {
            return Err(LoadError::StructSize {
                path: shown,
                found: header.struct_size,
                expected,
                version: abi::ABI_VERSION,
            });
        }
        // SAFETY: checked to be a version-1 vtable of the right size; it is static.
        let vtable: &'static VTable = unsafe { &*raw };
        let path: &'static Path = Box::leak(PathBuf::from(path).into_boxed_path());
        Ok(Library { vtable, path })
    }

    /// The library's file, as the experiment named it.
    pub fn path(&self) -> &Path {
        self.path
    }

    /// The vtable's flags (`abi::FLAG_*`).
    pub fn flags(&self) -> u32 {
        self.vtable.flags
    }

    /// Paced by hardware: one instance for the whole run, its trials one after the other.
    pub fn is_real_time(&self) -> bool {
        self.flags() & abi::FLAG_REAL_TIME != 0
    }

    /// Its instances must not run at the same time (a real-time plugin's cannot either).
    pub fn is_serial(&self) -> bool {
        self.flags() & (abi::FLAG_SERIAL | abi::FLAG_REAL_TIME) != 0
    }

    /// Whether this library's ABI carries these joints: ABI 1 carries the shoulder's two
    /// ([`softtrack_api::SHOULDER`], in that order) and no names.
    pub fn check_joints(&self, joints: &[JointSpec]) -> Result<(), BackendError> {
        if softtrack_api::is_shoulder(joints) {
            return Ok(());
        }
        let names: Vec<&str> = joints.iter().map(|j| j.name.as_str()).collect();
        Err(BackendError::Open(format!(
            "{} is built for plugin ABI {}, which carries only the shoulder's joints {:?} in that order, \
             not {names:?}",
            self.path.display(),
            abi::ABI_VERSION,
            softtrack_api::SHOULDER
        )))
    }

    /// A new instance for a loop of `period_s`, with the experiment's joints and its
    /// `backend.config` as TOML text. ABI 1 carries the shoulder's two joints
    /// ([`softtrack_api::SHOULDER`]) and no names: any other joint set is refused here.
    pub fn create(&self, period_s: f64, joints: &[JointSpec], config: &str) -> Result<PluginBackend, BackendError> {
        self.check_joints(joints)?;
        let args = CreateArgs {
            struct_size: std::mem::size_of::<CreateArgs>() as u32,
            period_s,
            joints: [joints[0].model, joints[1].model],
            config: config.as_ptr(),
            config_len: config.len(),
        };
        let mut out: *mut Instance = std::ptr::null_mut();
        let mut buf = [0u8; 1024];
        // SAFETY: args and buf outlive the call; the plugin writes at most buf.len() bytes.
        let status = unsafe { (self.vtable.create)(&args, &mut out, buf.as_mut_ptr().cast::<c_char>(), buf.len()) };
        let message = || {
            let end = buf.iter().position(|&b| b == 0).unwrap_or(buf.len());
            String::from_utf8_lossy(&buf[..end]).into_owned()
        };
        match (status, NonNull::new(out)) {
            (abi::ST_OK, Some(instance)) => Ok(PluginBackend { lib: *self, instance }),
            (abi::ST_OK, None) => {
                Err(BackendError::Open(format!("{}: create returned no instance", self.path.display())))
            }
            (status, _) => Err(BackendError::Open(format!(
                "{}: create failed ({}): {}",
                self.path.display(),
                status_name(status),
                message()
            ))),
        }
    }
}

fn status_name(status: abi::Status) -> &'static str {
    match status {
        abi::ST_SENSOR => "sensor",
        abi::ST_ACTUATOR => "actuator",
        abi::ST_NOT_READY => "not ready",
        abi::ST_ERROR => "error",
        abi::ST_PANIC => "the plugin panicked",
        _ => "unknown status",
    }
}

/// One plugin instance as a Backend. Destroyed when dropped.
pub struct PluginBackend {
    lib: Library,
    instance: NonNull<Instance>,
}

// SAFETY: the ABI lets the host call an instance from any thread, one at a time, which
// `&mut self` guarantees.
unsafe impl Send for PluginBackend {}

impl PluginBackend {
    /// Turn a status into a result, with the instance's message on failure.
    fn check(&self, status: abi::Status) -> Result<(), BackendError> {
        if status == abi::ST_OK {
            return Ok(());
        }
        let mut buf = [0u8; 1024];
        // SAFETY: buf outlives the call; the plugin writes at most buf.len() bytes.
        let len = unsafe {
            (self.lib.vtable.last_error)(self.instance.as_ptr(), buf.as_mut_ptr().cast::<c_char>(), buf.len())
        };
        let end = buf.iter().position(|&b| b == 0).unwrap_or(buf.len()).min(len);
        let mut message = String::from_utf8_lossy(&buf[..end]).into_owned();
        if len > end {
            message += " …";
        }
        let path = self.lib.path.display();
        Err(match status {
            abi::ST_SENSOR => BackendError::Sensor(message),
            abi::ST_ACTUATOR => BackendError::Actuator(message),
            abi::ST_NOT_READY => BackendError::NotReady(message),
            abi::ST_PANIC => BackendError::Other(format!("plugin {path} panicked: {message}")),
            _ => BackendError::Other(format!("plugin {path} ({}): {message}", status_name(status))),
        })
    }
}

impl Backend for PluginBackend {
    fn reset(&mut self, initial_angle: &[f64], seed: u64) -> Result<(), BackendError> {
        // The C side reads exactly two.
        if initial_angle.len() != 2 {
            return Err(BackendError::Other(format!(
                "{} initial angles for a plugin of 2 joints",
                initial_angle.len()
            )));
        }
        // SAFETY: a live instance; the array outlives the call and holds the two it reads.
        let status = unsafe { (self.lib.vtable.reset)(self.instance.as_ptr(), initial_angle.as_ptr(), seed) };
        self.check(status)
    }

    fn read(&mut self, sample: &mut Sample) -> Result<(), BackendError> {
        let mut out = abi::Sample::default();
        // SAFETY: a live instance; `out` outlives the call.
        let status = unsafe { (self.lib.vtable.read)(self.instance.as_ptr(), &mut out) };
        self.check(status)?;
        let joint = |j: abi::JointSample| {
            let has = |flag| j.flags & flag != 0;
            JointSample {
                angle: j.angle,
                velocity: has(abi::HAS_VELOCITY).then_some(j.velocity),
                true_angle: has(abi::HAS_TRUE_ANGLE).then_some(j.true_angle),
                true_velocity: has(abi::HAS_TRUE_VELOCITY).then_some(j.true_velocity),
            }
        };
        for (to, from) in sample.joints.iter_mut().zip(out.joints) {
            *to = joint(from);
        }
        sample.time_s = out.time_s;
        sample.missed = out.missed;
        Ok(())
    }

    fn write(&mut self, command: &Command) -> Result<(), BackendError> {
        if command.pwm_percent.len() != 2 {
            return Err(BackendError::Actuator(format!(
                "{} PWM values for a plugin of 2 joints",
                command.pwm_percent.len()
            )));
        }
        // SAFETY: a live instance; the array outlives the call and holds the two it reads.
        let status = unsafe { (self.lib.vtable.write)(self.instance.as_ptr(), command.pwm_percent.as_ptr()) };
        self.check(status)
    }

    fn safe_stop(&mut self) -> Result<(), BackendError> {
        // SAFETY: a live instance.
        let status = unsafe { (self.lib.vtable.safe_stop)(self.instance.as_ptr()) };
        self.check(status)
    }

    fn is_real_time(&self) -> bool {
        self.lib.is_real_time()
    }
}

impl Drop for PluginBackend {
    fn drop(&mut self) {
        // SAFETY: the instance is live and never used again.
        unsafe { (self.lib.vtable.destroy)(self.instance.as_ptr()) }
    }
}
