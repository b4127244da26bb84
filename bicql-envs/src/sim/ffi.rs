//! Declarations of the C shim in `guard.c` and the handling of its status codes.

use super::SimError;
use mujoco_sys::{mjData, mjModel, mjVFS};
use std::ffi::{c_char, c_int, CStr};

pub(crate) const ERROR: c_int = 1;
pub(crate) const UNSTABLE: c_int = 2;
pub(crate) const WARNINGS: c_int = 4;

extern "C" {
    pub(crate) fn bicql_install_fallback_handlers();
    fn bicql_last_error() -> *const c_char;
    fn bicql_take_warnings(out: *mut c_char, capacity: usize) -> usize;
    pub(crate) fn bicql_load_xml(
        filename: *const c_char,
        vfs: *const mjVFS,
        error: *mut c_char,
        error_size: c_int,
        out: *mut *mut mjModel,
    ) -> c_int;
    pub(crate) fn bicql_make_data(m: *const mjModel, out: *mut *mut mjData) -> c_int;
    pub(crate) fn bicql_copy_data(m: *const mjModel, src: *const mjData, out: *mut *mut mjData) -> c_int;
    pub(crate) fn bicql_reset_data(m: *const mjModel, d: *mut mjData) -> c_int;
    pub(crate) fn bicql_forward(m: *const mjModel, d: *mut mjData) -> c_int;
    pub(crate) fn bicql_step(
        m: *const mjModel,
        d: *mut mjData,
        nstep: c_int,
        rne_post: c_int,
        failed_substep: *mut c_int,
        failed_time: *mut f64,
    ) -> c_int;
    #[cfg(test)]
    pub(crate) fn bicql_raise_error_for_test(msg: *const c_char) -> c_int;
    #[cfg(test)]
    pub(crate) fn bicql_raise_warning_for_test(msg: *const c_char) -> c_int;
}

/// Sends the warnings the shim collected on this thread to the log.
pub(crate) fn drain_warnings(status: c_int) {
    if status & WARNINGS == 0 {
        return;
    }
    let mut buffer = vec![0 as c_char; 4096];
    // SAFETY: the buffer has the capacity we pass; the shim NUL-terminates within it.
    let n = unsafe { bicql_take_warnings(buffer.as_mut_ptr(), buffer.len()) };
    // SAFETY: the shim wrote a NUL-terminated string of n bytes into the buffer.
    let text = unsafe { CStr::from_ptr(buffer.as_ptr()) }.to_string_lossy();
    debug_assert!(text.len() <= n);
    for line in text.lines().filter(|l| !l.trim().is_empty()) {
        log::warn!(target: "mujoco", "{line}");
    }
}

/// Turns a shim status into a result, logging warnings; `call` names the MuJoCo function.
pub(crate) fn check(status: c_int, call: &'static str) -> Result<(), SimError> {
    drain_warnings(status);
    if status & ERROR != 0 {
        return Err(SimError::Mujoco { call, message: last_error() });
    }
    Ok(())
}

/// The message of the last MuJoCo fatal error on this thread.
pub(crate) fn last_error() -> String {
    // SAFETY: the shim returns a pointer to its thread-local, NUL-terminated buffer.
    unsafe { CStr::from_ptr(bicql_last_error()) }.to_string_lossy().trim().to_string()
}
