//! [`Model`]: an owned, compiled MuJoCo model.

use super::ffi;
use super::SimError;
use mujoco_sys as sys;
use std::ffi::{c_char, CStr, CString};
use std::path::Path;
use std::ptr::NonNull;
use std::sync::OnceLock;

/// The MuJoCo release bicql is built and checked against (`mj_version()` of 2.2.2).
pub const MUJOCO_VERSION: i32 = 222;

/// The name under which an in-memory MJCF string is put into MuJoCo's virtual file system.
const VFS_MODEL_NAME: &str = "model.xml";

/// A compiled MuJoCo model (`mjModel`), freed on drop.
///
/// `Send + Sync`: MuJoCo's simulation functions take the model as `const mjModel*` and never
/// write it, so many [`Data`](super::Data) on many threads can share one model in an `Arc`.
pub struct Model {
    ptr: NonNull<sys::mjModel>,
}

// SAFETY: the model is immutable after compilation (the safe API exposes no mutation) and
// MuJoCo reads it concurrently without synchronisation by design (one mjData per thread).
unsafe impl Send for Model {}
// SAFETY: as above; shared references only read.
unsafe impl Sync for Model {}

impl Drop for Model {
    fn drop(&mut self) {
        // SAFETY: the pointer came from mj_loadXML and is freed exactly once, here.
        unsafe { sys::mj_deleteModel(self.ptr.as_ptr()) }
    }
}

impl std::fmt::Debug for Model {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("Model")
            .field("nq", &self.nq())
            .field("nv", &self.nv())
            .field("nu", &self.nu())
            .field("nbody", &self.nbody())
            .field("timestep", &self.timestep())
            .finish()
    }
}

/// Checks once per process that the library loaded at run time is 2.2.2, and installs the
/// shim's fallback handlers so that no MuJoCo call can exit() the process or write a log file.
pub(crate) fn ensure_runtime() -> Result<(), SimError> {
    static CHECK: OnceLock<Result<(), SimError>> = OnceLock::new();
    CHECK
        .get_or_init(|| {
            // SAFETY: mj_version takes no arguments and cannot fail.
            let found = unsafe { sys::mj_version() };
            if found != MUJOCO_VERSION {
                return Err(SimError::Version { found, expected: MUJOCO_VERSION });
            }
            // SAFETY: sets MuJoCo's global user handlers only where none is set; called once.
            unsafe { ffi::bicql_install_fallback_handlers() };
            Ok(())
        })
        .clone()
}

impl Model {
    /// Loads and compiles an MJCF (or URDF) file. Assets it references are resolved relative
    /// to the file, as MuJoCo does.
    pub fn from_xml_file(path: impl AsRef<Path>) -> Result<Model, SimError> {
        let path = path.as_ref();
        let source_name = path.display().to_string();
        if !path.is_file() {
            return Err(SimError::Load { source_name, message: "no such file".into() });
        }
        let c_path = CString::new(path.as_os_str().as_encoded_bytes()).map_err(|_| SimError::Load {
            source_name: source_name.clone(),
            message: "path contains a NUL byte".into(),
        })?;
        Self::load(&c_path, None, source_name)
    }

    /// Compiles an MJCF document held in memory.
    ///
    /// MuJoCo 2.2.2 has no string loader, so the text is put into a virtual file system
    /// (`mjVFS`, about 2 MB, allocated on the heap) under the name `model.xml`.
    pub fn from_xml_str(xml: &str) -> Result<Model, SimError> {
        Self::from_xml_str_with_assets(xml, &[])
    }

    /// Compiles an MJCF document held in memory, with the files it references (meshes,
    /// height fields, included MJCF) given by name.
    pub fn from_xml_str_with_assets(xml: &str, assets: &[(&str, &[u8])]) -> Result<Model, SimError> {
        let source_name = "<in-memory MJCF>".to_string();
        let mut vfs = Vfs::new()?;
        vfs.add(VFS_MODEL_NAME, xml.as_bytes())?;
        for (name, bytes) in assets {
            vfs.add(name, bytes)?;
        }
        let name = CString::new(VFS_MODEL_NAME).expect("constant has no NUL");
        Self::load(&name, Some(&vfs), source_name)
    }

    fn load(filename: &CStr, vfs: Option<&Vfs>, source_name: String) -> Result<Model, SimError> {
        ensure_runtime()?;
        let mut message = vec![0 as c_char; 2048];
        let mut model: *mut sys::mjModel = std::ptr::null_mut();
        let vfs_ptr = vfs.map_or(std::ptr::null(), |v| v.as_ptr());
        // SAFETY: filename is NUL-terminated, vfs is null or a live initialised mjVFS, the
        // message buffer has the size we pass, and `model` receives the result.
        let status = unsafe {
            ffi::bicql_load_xml(filename.as_ptr(), vfs_ptr, message.as_mut_ptr(), message.len() as i32, &mut model)
        };
        ffi::drain_warnings(status);
        // SAFETY: MuJoCo NUL-terminates the message within the buffer (it was zeroed too).
        let text = unsafe { CStr::from_ptr(message.as_ptr()) }.to_string_lossy().trim().to_string();
        match NonNull::new(model) {
            // Load success is the non-null pointer; a message alongside it is a compile warning.
            Some(ptr) => {
                if !text.is_empty() {
                    log::warn!(target: "mujoco", "{source_name}: {text}");
                }
                Ok(Model { ptr })
            }
            None => {
                let message = if status & ffi::ERROR != 0 && text.is_empty() { ffi::last_error() } else { text };
                Err(SimError::Load { source_name, message })
            }
        }
    }

    /// The raw model, for calls into `mujoco_sys` this layer does not wrap. It stays valid
    /// while `self` lives; MuJoCo must not be asked to write through it.
    pub fn as_ptr(&self) -> *const sys::mjModel {
        self.ptr.as_ptr()
    }

    fn raw(&self) -> &sys::mjModel {
        // SAFETY: the pointer is valid for self's lifetime and the model is never mutated.
        unsafe { self.ptr.as_ref() }
    }

    /// Number of generalised coordinates.
    pub fn nq(&self) -> usize {
        self.raw().nq as usize
    }
    /// Number of degrees of freedom.
    pub fn nv(&self) -> usize {
        self.raw().nv as usize
    }
    /// Number of actuators (the action size).
    pub fn nu(&self) -> usize {
        self.raw().nu as usize
    }
    /// Number of actuator activations.
    pub fn na(&self) -> usize {
        self.raw().na as usize
    }
    /// Number of bodies, the world included.
    pub fn nbody(&self) -> usize {
        self.raw().nbody as usize
    }
    /// Number of geoms.
    pub fn ngeom(&self) -> usize {
        self.raw().ngeom as usize
    }
    /// The integration time step in seconds (`opt.timestep`).
    pub fn timestep(&self) -> f64 {
        self.raw().opt.timestep
    }

    /// The initial configuration `qpos0`.
    pub fn qpos0(&self) -> &[f64] {
        // SAFETY: qpos0 holds nq doubles for the model's lifetime.
        unsafe { std::slice::from_raw_parts(self.raw().qpos0, self.nq()) }
    }

    /// Body masses, one per body.
    pub fn body_mass(&self) -> &[f64] {
        // SAFETY: body_mass holds nbody doubles for the model's lifetime.
        unsafe { std::slice::from_raw_parts(self.raw().body_mass, self.nbody()) }
    }

    /// Control ranges, `[low, high]` per actuator.
    pub fn actuator_ctrlrange(&self) -> Vec<[f64; 2]> {
        // SAFETY: actuator_ctrlrange holds 2·nu doubles for the model's lifetime.
        let flat = unsafe { std::slice::from_raw_parts(self.raw().actuator_ctrlrange, 2 * self.nu()) };
        flat.chunks_exact(2).map(|c| [c[0], c[1]]).collect()
    }

    /// Whether actuator `i` clamps its control to its range.
    pub fn actuator_ctrllimited(&self, i: usize) -> bool {
        assert!(i < self.nu(), "actuator index {i} out of range (nu = {})", self.nu());
        // SAFETY: actuator_ctrllimited holds nu bytes; i < nu was checked.
        unsafe { *self.raw().actuator_ctrllimited.add(i) != 0 }
    }

    /// The id of the named object of a kind, if the model has one.
    fn name_to_id(&self, kind: sys::mjtObj, name: &str) -> Option<usize> {
        let name = CString::new(name).ok()?;
        // SAFETY: the model is valid and the name NUL-terminated; mj_name2id only reads.
        let id = unsafe { sys::mj_name2id(self.as_ptr(), kind.0 as i32, name.as_ptr()) };
        (id >= 0).then_some(id as usize)
    }

    /// The id of the body called `name`.
    pub fn body_id(&self, name: &str) -> Option<usize> {
        self.name_to_id(sys::mjtObj::mjOBJ_BODY, name)
    }

    /// The id of the joint called `name`.
    pub fn joint_id(&self, name: &str) -> Option<usize> {
        self.name_to_id(sys::mjtObj::mjOBJ_JOINT, name)
    }
}

/// An owned, heap-allocated MuJoCo virtual file system (`mjVFS` is ~2 MB: never on the stack).
struct Vfs {
    raw: Box<sys::mjVFS>,
}

impl Vfs {
    fn new() -> Result<Vfs, SimError> {
        ensure_runtime()?;
        // SAFETY: mjVFS is plain C data (ints, chars, pointers) for which all-zero is valid;
        // mj_defaultVFS then initialises it as MuJoCo expects.
        let mut raw: Box<sys::mjVFS> = unsafe { Box::new_zeroed().assume_init() };
        // SAFETY: raw points at a live mjVFS.
        unsafe { sys::mj_defaultVFS(raw.as_mut()) };
        Ok(Vfs { raw })
    }

    fn add(&mut self, name: &str, bytes: &[u8]) -> Result<(), SimError> {
        let invalid = |why: String| SimError::InvalidInput(format!("cannot add {name:?} to MuJoCo's VFS: {why}"));
        let c_name = CString::new(name).map_err(|_| invalid("the name contains a NUL byte".into()))?;
        if name.len() >= sys::mjMAXVFSNAME as usize {
            return Err(invalid(format!("names are limited to {} bytes", sys::mjMAXVFSNAME - 1)));
        }
        let size = i32::try_from(bytes.len()).map_err(|_| invalid("larger than 2 GiB".into()))?;
        // SAFETY: the VFS is initialised and the name NUL-terminated.
        let status = unsafe { sys::mj_makeEmptyFileVFS(self.raw.as_mut(), c_name.as_ptr(), size) };
        match status {
            0 => {}
            1 => return Err(invalid("the VFS is full".into())),
            2 => return Err(invalid("a file of that name is already there".into())),
            other => return Err(invalid(format!("mj_makeEmptyFileVFS returned {other}"))),
        }
        // SAFETY: mj_makeEmptyFileVFS succeeded, so the new file is the last one and owns a
        // buffer of exactly `size` bytes.
        unsafe {
            let index = (self.raw.nfile - 1) as usize;
            let dest = self.raw.filedata[index] as *mut u8;
            std::ptr::copy_nonoverlapping(bytes.as_ptr(), dest, bytes.len());
        }
        Ok(())
    }

    fn as_ptr(&self) -> *const sys::mjVFS {
        self.raw.as_ref()
    }
}

impl Drop for Vfs {
    fn drop(&mut self) {
        // SAFETY: frees the file buffers MuJoCo allocated; the Box then frees the struct.
        unsafe { sys::mj_deleteVFS(self.raw.as_mut()) }
    }
}
