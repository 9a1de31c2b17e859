//! The host side: load a plugin library, check it before calling anything, and drive its
//! instances through the Backend trait with every status checked.

use std::ffi::{CString, c_char};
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
    #[error("{path}: no symbol softtrack_backend_v2 (or _v1): not a softtrack plugin")]
    MissingSymbol { path: String },
    #[error("{path}: built for plugin ABI version {found}, this softtrack speaks versions 1 and 2")]
    Version { path: String, found: u32 },
    #[error(
        "{path}: its vtable is {found} bytes, ABI version {version} has {expected}: built against another softtrack_plugin.h"
    )]
    StructSize { path: String, found: u32, expected: u32, version: u32 },
    #[error("{path}: softtrack_backend_v{version} returned a null vtable")]
    NullVTable { path: String, version: u32 },
}

/// The vtable of a checked library, of the version it was built for.
#[derive(Clone, Copy, Debug)]
enum Abi {
    V1(&'static abi::v1::VTable),
    V2(&'static VTable),
}

/// A loaded, checked plugin library. Libraries are never unloaded: an instance, a thread
/// or a pointer the plugin handed out may outlive any point the host could pick.
#[derive(Clone, Copy, Debug)]
pub struct Library {
    abi: Abi,
    path: &'static Path,
}

impl PartialEq for Library {
    fn eq(&self, other: &Self) -> bool {
        match (self.abi, other.abi) {
            (Abi::V1(a), Abi::V1(b)) => std::ptr::eq(a, b),
            (Abi::V2(a), Abi::V2(b)) => std::ptr::eq(a, b),
            _ => false,
        }
    }
}

/// The vtable a library's entry `symbol` returns, checked to be of `version` and of `T`'s
/// size; `None` if the library has no such symbol.
fn checked_vtable<T>(
    lib: &'static libloading::Library,
    symbol: &[u8],
    version: u32,
    shown: &str,
) -> Result<Option<&'static T>, LoadError> {
    // SAFETY: the symbol's type is the ABI's; a library that exports the name with another
    // type breaks the ABI, which no check can see.
    let Ok(entry) = (unsafe { lib.get::<unsafe extern "C" fn() -> *const T>(symbol) }) else { return Ok(None) };
    // SAFETY: the entry point takes nothing and returns a pointer to a static.
    let raw = unsafe { entry() };
    if raw.is_null() {
        return Err(LoadError::NullVTable { path: shown.into(), version });
    }
    // Only the header is read until it has been checked.
    // SAFETY: every version's vtable starts with this header.
    let header = unsafe { *(raw as *const VTableHeader) };
    if header.abi_version != version {
        return Err(LoadError::Version { path: shown.into(), found: header.abi_version });
    }
    let expected = std::mem::size_of::<T>() as u32;
    if header.struct_size != expected {
        return Err(LoadError::StructSize { path: shown.into(), found: header.struct_size, expected, version });
    }
    // SAFETY: checked to be a vtable of this version and size; it is static.
    Ok(Some(unsafe { &*raw }))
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
        let abi = if let Some(v2) = checked_vtable(lib, abi::ENTRY_SYMBOL, abi::ABI_VERSION, &shown)? {
            Abi::V2(v2)
        } else if let Some(v1) = checked_vtable(lib, abi::v1::ENTRY_SYMBOL, abi::v1::ABI_VERSION, &shown)? {
            Abi::V1(v1)
        } else {
            // Say which version it was built for, if it is a softtrack plugin at all.
            for found in (0..16).filter(|&v| v != abi::ABI_VERSION && v != abi::v1::ABI_VERSION) {
                let name = format!("softtrack_backend_v{found}\0");
                // SAFETY: only looked up, never called.
                if unsafe { lib.get::<unsafe extern "C" fn()>(name.as_bytes()) }.is_ok() {
                    return Err(LoadError::Version { path: shown, found });
                }
            }
            return Err(LoadError::MissingSymbol { path: shown });
        };
        let path: &'static Path = Box::leak(PathBuf::from(path).into_boxed_path());
        Ok(Library { abi, path })
    }

    /// The library's file, as the experiment named it.
    pub fn path(&self) -> &Path {
        self.path
    }

    /// The ABI version the library was built for.
    pub fn abi_version(&self) -> u32 {
        match self.abi {
            Abi::V1(_) => abi::v1::ABI_VERSION,
            Abi::V2(_) => abi::ABI_VERSION,
        }
    }

    /// The vtable's flags (`abi::FLAG_*`).
    pub fn flags(&self) -> u32 {
        match self.abi {
            Abi::V1(v) => v.flags,
            Abi::V2(v) => v.flags,
        }
    }

    /// Paced by hardware: one instance for the whole run, its trials one after the other.
    pub fn is_real_time(&self) -> bool {
        self.flags() & abi::FLAG_REAL_TIME != 0
    }

    /// Its instances must not run at the same time (a real-time plugin's cannot either).
    pub fn is_serial(&self) -> bool {
        self.flags() & (abi::FLAG_SERIAL | abi::FLAG_REAL_TIME) != 0
    }

    /// Whether this library's ABI carries these joints: ABI 2 carries any 1 to 256; ABI 1
    /// the shoulder's two ([`softtrack_api::SHOULDER`], in that order) and no names.
    pub fn check_joints(&self, joints: &[JointSpec]) -> Result<(), BackendError> {
        let carried = match self.abi {
            Abi::V1(_) => softtrack_api::is_shoulder(joints),
            Abi::V2(_) => !joints.is_empty() && joints.len() <= abi::MAX_JOINTS as usize,
        };
        if carried {
            return Ok(());
        }
        let names: Vec<&str> = joints.iter().map(|j| j.name.as_str()).collect();
        Err(BackendError::Open(match self.abi {
            Abi::V1(_) => format!(
                "{} is built for plugin ABI 1, which carries only the shoulder's joints {:?} in that order, \
                 not {names:?}: rebuild it against softtrack_plugin.h (ABI 2) for other joints",
                self.path.display(),
                softtrack_api::SHOULDER
            ),
            Abi::V2(_) => format!("{} joints: plugin ABI 2 carries 1 to {}", joints.len(), abi::MAX_JOINTS),
        }))
    }

    /// A new instance for a loop of `period_s`, with the experiment's joints and its
    /// `backend.config` as TOML text. A joint set the library's ABI does not carry is
    /// refused here ([`Library::check_joints`]).
    pub fn create(&self, period_s: f64, joints: &[JointSpec], config: &str) -> Result<PluginBackend, BackendError> {
        self.check_joints(joints)?;
        let mut out: *mut Instance = std::ptr::null_mut();
        let mut buf = [0u8; 1024];
        let error = buf.as_mut_ptr().cast::<c_char>();
        let status = match self.abi {
            Abi::V1(v) => {
                let args = abi::v1::CreateArgs {
                    struct_size: std::mem::size_of::<abi::v1::CreateArgs>() as u32,
                    period_s,
                    joints: [joints[0].model, joints[1].model],
                    config: config.as_ptr(),
                    config_len: config.len(),
                };
                // SAFETY: args and buf outlive the call; the plugin writes at most buf.len() bytes.
                unsafe { (v.create)(&args, &mut out, error, buf.len()) }
            }
            Abi::V2(v) => {
                // Names are checked to be ASCII letters, digits and `_`, so none holds a NUL.
                let names: Vec<CString> = joints
                    .iter()
                    .map(|j| CString::new(j.name.as_str()).map_err(|e| BackendError::Open(e.to_string())))
                    .collect::<Result<_, _>>()?;
                let specs: Vec<abi::Joint> = joints
                    .iter()
                    .zip(&names)
                    .map(|(j, name)| abi::Joint { name: name.as_ptr(), model: j.model })
                    .collect();
                let args = CreateArgs {
                    struct_size: std::mem::size_of::<CreateArgs>() as u32,
                    joint_count: specs.len() as u32,
                    period_s,
                    joints: specs.as_ptr(),
                    config: config.as_ptr(),
                    config_len: config.len(),
                };
                // SAFETY: args, the joints, their names and buf outlive the call; the plugin
                // writes at most buf.len() bytes.
                unsafe { (v.create)(&args, &mut out, error, buf.len()) }
            }
        };
        let message = || {
            let end = buf.iter().position(|&b| b == 0).unwrap_or(buf.len());
            String::from_utf8_lossy(&buf[..end]).into_owned()
        };
        match (status, NonNull::new(out)) {
            (abi::ST_OK, Some(instance)) => {
                Ok(PluginBackend { lib: *self, instance, joints: vec![abi::JointSample::default(); joints.len()] })
            }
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
    /// The array an ABI 2 `read` fills, one per joint, made once.
    joints: Vec<abi::JointSample>,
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
        let (instance, out) = (self.instance.as_ptr(), buf.as_mut_ptr().cast::<c_char>());
        // SAFETY: buf outlives the call; the plugin writes at most buf.len() bytes.
        let len = unsafe {
            match self.lib.abi {
                Abi::V1(v) => (v.last_error)(instance, out, buf.len()),
                Abi::V2(v) => (v.last_error)(instance, out, buf.len()),
            }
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

    /// `values` has one entry per joint: the C side reads exactly that many.
    fn one_per_joint(&self, values: &[f64], what: &str) -> Result<(), String> {
        if values.len() == self.joints.len() {
            return Ok(());
        }
        Err(format!("{} {what} for a plugin of {} joints", values.len(), self.joints.len()))
    }
}

/// A sample of the ABI as the contract's, by its flags.
fn joint_sample(j: &abi::JointSample) -> JointSample {
    let has = |flag| j.flags & flag != 0;
    JointSample {
        angle: j.angle,
        velocity: has(abi::HAS_VELOCITY).then_some(j.velocity),
        true_angle: has(abi::HAS_TRUE_ANGLE).then_some(j.true_angle),
        true_velocity: has(abi::HAS_TRUE_VELOCITY).then_some(j.true_velocity),
    }
}

impl Backend for PluginBackend {
    fn reset(&mut self, initial_angle: &[f64], seed: u64) -> Result<(), BackendError> {
        self.one_per_joint(initial_angle, "initial angles").map_err(BackendError::Other)?;
        let (instance, initial) = (self.instance.as_ptr(), initial_angle.as_ptr());
        // SAFETY: a live instance; the array outlives the call and holds one per joint.
        let status = unsafe {
            match self.lib.abi {
                Abi::V1(v) => (v.reset)(instance, initial, seed),
                Abi::V2(v) => (v.reset)(instance, initial, seed),
            }
        };
        self.check(status)
    }

    fn read(&mut self, sample: &mut Sample) -> Result<(), BackendError> {
        let instance = self.instance.as_ptr();
        let (time_s, missed) = match self.lib.abi {
            Abi::V1(v) => {
                let mut out = abi::v1::Sample::default();
                // SAFETY: a live instance; `out` outlives the call.
                self.check(unsafe { (v.read)(instance, &mut out) })?;
                self.joints.copy_from_slice(&out.joints);
                (out.time_s, out.missed)
            }
            Abi::V2(v) => {
                self.joints.fill(abi::JointSample::default());
                let mut out = abi::Sample {
                    time_s: 0.0,
                    missed: 0,
                    joint_count: self.joints.len() as u32,
                    joints: self.joints.as_mut_ptr(),
                };
                // SAFETY: a live instance; `out` and the array it points at outlive the call.
                self.check(unsafe { (v.read)(instance, &mut out) })?;
                (out.time_s, out.missed)
            }
        };
        for (to, from) in sample.joints.iter_mut().zip(&self.joints) {
            *to = joint_sample(from);
        }
        sample.time_s = time_s;
        sample.missed = missed;
        Ok(())
    }

    fn write(&mut self, command: &Command) -> Result<(), BackendError> {
        self.one_per_joint(&command.pwm_percent, "PWM values").map_err(BackendError::Actuator)?;
        let (instance, pwm) = (self.instance.as_ptr(), command.pwm_percent.as_ptr());
        // SAFETY: a live instance; the array outlives the call and holds one per joint.
        let status = unsafe {
            match self.lib.abi {
                Abi::V1(v) => (v.write)(instance, pwm),
                Abi::V2(v) => (v.write)(instance, pwm),
            }
        };
        self.check(status)
    }

    fn safe_stop(&mut self) -> Result<(), BackendError> {
        let instance = self.instance.as_ptr();
        // SAFETY: a live instance.
        let status = unsafe {
            match self.lib.abi {
                Abi::V1(v) => (v.safe_stop)(instance),
                Abi::V2(v) => (v.safe_stop)(instance),
            }
        };
        self.check(status)
    }

    fn is_real_time(&self) -> bool {
        self.lib.is_real_time()
    }
}

impl Drop for PluginBackend {
    fn drop(&mut self) {
        // SAFETY: the instance is live and never used again.
        unsafe {
            match self.lib.abi {
                Abi::V1(v) => (v.destroy)(self.instance.as_ptr()),
                Abi::V2(v) => (v.destroy)(self.instance.as_ptr()),
            }
        }
    }
}
