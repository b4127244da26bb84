//! [`Data`]: the simulation state of one model instance.

use super::ffi;
use super::{Model, SimError};
use mujoco_sys as sys;
use std::ptr::NonNull;
use std::sync::Arc;

/// An owned `mjData` bound to its [`Model`], freed on drop.
///
/// `Send` (not `Sync`): move it to another thread and step it there; stepping needs
/// `&mut self`, so two threads never touch one `Data` at once.
pub struct Data {
    ptr: NonNull<sys::mjData>,
    model: Arc<Model>,
}

// SAFETY: an mjData is plain memory owned by this value; MuJoCo keeps no thread affinity
// for it, and all mutation goes through &mut self.
unsafe impl Send for Data {}

impl Drop for Data {
    fn drop(&mut self) {
        // SAFETY: the pointer came from mj_makeData and is freed exactly once, here.
        unsafe { sys::mj_deleteData(self.ptr.as_ptr()) }
    }
}

impl Clone for Data {
    /// A deep copy of the whole state (for snapshots and branching rollouts).
    ///
    /// # Panics
    /// Only if MuJoCo cannot allocate the copy (out of memory), as `Vec` would.
    fn clone(&self) -> Data {
        self.try_clone().expect("MuJoCo could not allocate a copy of mjData")
    }
}

impl std::fmt::Debug for Data {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("Data")
            .field("time", &self.time())
            .field("qpos", &self.qpos())
            .field("qvel", &self.qvel())
            .finish()
    }
}

macro_rules! array_accessors {
    ($(#[$doc:meta])* $get:ident, $get_mut:ident, $field:ident, $len:expr) => {
        $(#[$doc])*
        pub fn $get(&self) -> &[f64] {
            let len = $len(&*self.model);
            // SAFETY: mj_makeData allocated this array with `len` doubles; it lives as long as self.
            unsafe { std::slice::from_raw_parts(self.raw().$field, len) }
        }
        $(#[$doc])*
        pub fn $get_mut(&mut self) -> &mut [f64] {
            let len = $len(&*self.model);
            // SAFETY: as above, and &mut self makes this the only reference.
            unsafe { std::slice::from_raw_parts_mut(self.raw_mut().$field, len) }
        }
    };
}

impl Data {
    /// Allocates a state for `model`, at the model's initial configuration.
    pub fn new(model: Arc<Model>) -> Result<Data, SimError> {
        super::model::ensure_runtime()?;
        let mut ptr: *mut sys::mjData = std::ptr::null_mut();
        // SAFETY: the model is valid; the shim writes the new data or null into `ptr`.
        let status = unsafe { ffi::bicql_make_data(model.as_ptr(), &mut ptr) };
        ffi::check(status, "mj_makeData")?;
        let ptr = NonNull::new(ptr)
            .ok_or(SimError::Mujoco { call: "mj_makeData", message: "could not allocate mjData".into() })?;
        Ok(Data { ptr, model })
    }

    /// A deep copy of the state.
    pub fn try_clone(&self) -> Result<Data, SimError> {
        let mut ptr: *mut sys::mjData = std::ptr::null_mut();
        // SAFETY: model and source data are valid and belong together.
        let status = unsafe { ffi::bicql_copy_data(self.model.as_ptr(), self.ptr.as_ptr(), &mut ptr) };
        ffi::check(status, "mj_copyData")?;
        let ptr = NonNull::new(ptr)
            .ok_or(SimError::Mujoco { call: "mj_copyData", message: "could not allocate mjData".into() })?;
        Ok(Data { ptr, model: self.model.clone() })
    }

    /// The model this state belongs to.
    pub fn model(&self) -> &Arc<Model> {
        &self.model
    }

    /// The raw data, for calls into `mujoco_sys` this layer does not wrap; valid while
    /// `self` lives.
    pub fn as_mut_ptr(&mut self) -> *mut sys::mjData {
        self.ptr.as_ptr()
    }

    fn raw(&self) -> &sys::mjData {
        // SAFETY: the pointer is valid for self's lifetime.
        unsafe { self.ptr.as_ref() }
    }

    fn raw_mut(&mut self) -> &mut sys::mjData {
        // SAFETY: the pointer is valid and &mut self is exclusive.
        unsafe { self.ptr.as_mut() }
    }

    /// `mj_resetData`: qpos = qpos0, qvel = 0, ctrl = 0, time = 0, warm start cleared.
    pub fn reset(&mut self) -> Result<(), SimError> {
        // SAFETY: model and data are valid and belong together.
        let status = unsafe { ffi::bicql_reset_data(self.model.as_ptr(), self.ptr.as_ptr()) };
        ffi::check(status, "mj_resetData")
    }

    /// `mj_forward`: computes every derived quantity (positions, forces, accelerations) of
    /// the current state without advancing time.
    pub fn forward(&mut self) -> Result<(), SimError> {
        // SAFETY: model and data are valid and belong together.
        let status = unsafe { ffi::bicql_forward(self.model.as_ptr(), self.ptr.as_ptr()) };
        ffi::check(status, "mj_forward")
    }

    /// `nstep` calls of `mj_step`. Fails with [`SimError::Unstable`] at the first substep
    /// that blew up (MuJoCo has then reset the state).
    pub fn step(&mut self, nstep: usize) -> Result<(), SimError> {
        self.step_impl(nstep, false)
    }

    /// `nstep` calls of `mj_step`, then `mj_rnePostConstraint`, which fills `cacc`,
    /// `cfrc_int` and `cfrc_ext` (after `mj_step` alone `cfrc_ext` is zero).
    pub fn step_with_contact_forces(&mut self, nstep: usize) -> Result<(), SimError> {
        self.step_impl(nstep, true)
    }

    fn step_impl(&mut self, nstep: usize, rne_post: bool) -> Result<(), SimError> {
        let nstep = i32::try_from(nstep).map_err(|_| SimError::InvalidInput(format!("nstep {nstep} is too large")))?;
        let (mut failed_substep, mut failed_time) = (-1, 0.0);
        // SAFETY: model and data are valid and belong together; the shim writes an int and a double.
        let status = unsafe {
            ffi::bicql_step(
                self.model.as_ptr(),
                self.ptr.as_ptr(),
                nstep,
                rne_post as i32,
                &mut failed_substep,
                &mut failed_time,
            )
        };
        ffi::check(status, "mj_step")?;
        if status & ffi::UNSTABLE != 0 {
            // Name the quantity whose check fired (its counter survives MuJoCo's reset).
            let (quantity, info) = [
                ("qpos", sys::mjtWarning::mjWARN_BADQPOS),
                ("qvel", sys::mjtWarning::mjWARN_BADQVEL),
                ("qacc", sys::mjtWarning::mjWARN_BADQACC),
            ]
            .into_iter()
            .map(|(name, kind)| (name, self.raw().warning[kind.0 as usize]))
            .find(|(_, w)| w.number > 0)
            .unwrap_or(("qacc", self.raw().warning[sys::mjtWarning::mjWARN_BADQACC.0 as usize]));
            return Err(SimError::Unstable {
                time: failed_time,
                substep: failed_substep.max(0) as usize,
                quantity,
                dof: info.lastinfo,
            });
        }
        Ok(())
    }

    /// `nstep` bare `mj_step` calls, outside the error guard and without the instability
    /// check: the reference loop that benchmarks compare [`Data::step`] with. A MuJoCo fatal
    /// error here aborts the process (with its message) instead of returning an error.
    #[doc(hidden)]
    pub fn bare_mj_step_loop(&mut self, nstep: usize) {
        let m = self.model.as_ptr();
        let d = self.ptr.as_ptr();
        for _ in 0..nstep {
            // SAFETY: model and data are valid and belong together; ensure_runtime installed
            // handlers under which a MuJoCo error aborts rather than exits or waits on stdin.
            unsafe { sys::mj_step(m, d) };
        }
    }

    /// Simulation time in seconds.
    pub fn time(&self) -> f64 {
        self.raw().time
    }

    /// Sets the simulation time.
    pub fn set_time(&mut self, time: f64) {
        self.raw_mut().time = time;
    }

    array_accessors!(
        /// Generalised positions (`nq`).
        qpos, qpos_mut, qpos, |m: &Model| m.nq()
    );
    array_accessors!(
        /// Generalised velocities (`nv`).
        qvel, qvel_mut, qvel, |m: &Model| m.nv()
    );
    array_accessors!(
        /// Actuator activations (`na`; empty for motor-only models).
        act, act_mut, act, |m: &Model| m.na()
    );
    array_accessors!(
        /// Controls (`nu`). MuJoCo clamps them to `ctrlrange` when it computes actuator
        /// forces, not in place.
        ctrl, ctrl_mut, ctrl, |m: &Model| m.nu()
    );
    array_accessors!(
        /// Accelerations of the last step's solver, used to warm-start the next (`nv`).
        qacc_warmstart, qacc_warmstart_mut, qacc_warmstart, |m: &Model| m.nv()
    );

    /// Body positions in the world frame, `[x, y, z]` per body. After `mj_step` they are
    /// those of the start of the last substep (MuJoCo computes positions before integrating).
    pub fn xpos(&self) -> &[[f64; 3]] {
        let nbody = self.model.nbody();
        // SAFETY: xpos holds 3·nbody doubles, laid out as nbody rows of [f64; 3].
        unsafe { std::slice::from_raw_parts(self.raw().xpos as *const [f64; 3], nbody) }
    }

    /// External contact forces per body in MuJoCo's com-based layout
    /// `[torque(3), force(3)]`, valid after [`Data::step_with_contact_forces`].
    pub fn cfrc_ext(&self) -> &[[f64; 6]] {
        let nbody = self.model.nbody();
        // SAFETY: cfrc_ext holds 6·nbody doubles, laid out as nbody rows of [f64; 6].
        unsafe { std::slice::from_raw_parts(self.raw().cfrc_ext as *const [f64; 6], nbody) }
    }

    /// Number of active contacts.
    pub fn ncon(&self) -> usize {
        self.raw().ncon as usize
    }

    /// How often MuJoCo raised the warning `kind` since the last reset.
    pub fn warning_count(&self, kind: sys::mjtWarning) -> i32 {
        self.raw().warning[kind.0 as usize].number
    }

    /// Sets qpos and qvel (and time, optionally), checking their lengths. Derived
    /// quantities are stale until [`Data::forward`] or a step.
    pub fn set_state(&mut self, qpos: &[f64], qvel: &[f64]) -> Result<(), SimError> {
        let (nq, nv) = (self.model.nq(), self.model.nv());
        if qpos.len() != nq {
            return Err(SimError::Shape { what: "qpos", expected: nq, got: qpos.len() });
        }
        if qvel.len() != nv {
            return Err(SimError::Shape { what: "qvel", expected: nv, got: qvel.len() });
        }
        self.qpos_mut().copy_from_slice(qpos);
        self.qvel_mut().copy_from_slice(qvel);
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::super::ffi;
    use super::*;
    use std::ffi::CString;

    const BALL: &str = r#"<mujoco><worldbody><geom type="plane" size="1 1 1"/>
        <body pos="0 0 1"><freejoint/><geom type="sphere" size="0.1"/></body></worldbody></mujoco>"#;

    #[test]
    fn mujoco_fatal_error_becomes_a_result() {
        let msg = CString::new("deliberate test error").unwrap();
        // SAFETY: the shim guards the call; the message is NUL-terminated.
        let status = unsafe { ffi::bicql_raise_error_for_test(msg.as_ptr()) };
        let err = ffi::check(status, "mju_error").unwrap_err();
        assert_eq!(err, SimError::Mujoco { call: "mju_error", message: "deliberate test error".into() });
        // The thread still works afterwards.
        let model = Arc::new(Model::from_xml_str(BALL).unwrap());
        Data::new(model).unwrap().step(10).unwrap();
    }

    #[test]
    fn warnings_do_not_write_a_log_file() {
        let msg = CString::new("deliberate test warning").unwrap();
        // SAFETY: the shim guards the call; the message is NUL-terminated.
        let status = unsafe { ffi::bicql_raise_warning_for_test(msg.as_ptr()) };
        assert_ne!(status & ffi::WARNINGS, 0, "the warning was not collected");
        ffi::check(status, "mju_warning").unwrap();
        assert!(!std::path::Path::new("MUJOCO_LOG.TXT").exists(), "MuJoCo wrote MUJOCO_LOG.TXT");
    }

    #[test]
    fn bad_xml_gives_mujocos_message() {
        let err = Model::from_xml_str("<mujoco><worldbody><body><geom type='nonsense'/></body></worldbody></mujoco>")
            .unwrap_err();
        match err {
            SimError::Load { message, .. } => {
                assert!(message.contains("nonsense") || message.contains("type"), "{message}")
            }
            other => panic!("unexpected error {other:?}"),
        }
        let err = Model::from_xml_str("not xml at all").unwrap_err();
        assert!(matches!(err, SimError::Load { .. }), "{err:?}");
        let err = Model::from_xml_file("no/such/model.xml").unwrap_err();
        assert!(err.to_string().contains("no/such/model.xml"), "{err}");
    }

    #[test]
    fn unstable_step_is_reported() {
        let model = Arc::new(Model::from_xml_str(BALL).unwrap());
        let mut data = Data::new(model).unwrap();
        data.qvel_mut()[0] = f64::NAN;
        let err = data.step(5).unwrap_err();
        assert!(matches!(err, SimError::Unstable { substep: 0, quantity: "qvel", dof: 0, .. }), "{err:?}");
        assert!(err.to_string().contains("in qvel at DOF 0"), "{err}");
        assert_eq!(data.warning_count(mujoco_sys::mjtWarning::mjWARN_BADQVEL), 1);
        // MuJoCo reset the state (and then finished that one mj_step from it).
        assert!((data.qpos()[2] - 1.0).abs() < 1e-3 && data.qvel()[0] == 0.0, "{data:?}");
    }

    #[test]
    fn unstable_step_reports_the_time_of_the_bad_state() {
        // Gravity along x of 5e9 m/s² adds 1e7 m/s to qvel[0] per 2 ms step: from just under
        // MuJoCo's bound of 1e10 the first substep is fine and the second starts from a bad state.
        let xml = BALL.replace("<worldbody>", r#"<option timestep="0.002" gravity="5e9 0 0"/><worldbody>"#);
        let model = Arc::new(Model::from_xml_str(&xml).unwrap());
        let dt = model.timestep();
        let mut data = Data::new(model).unwrap();
        data.step(3).unwrap();
        data.qvel_mut()[0] = 9.995e9;
        let err = data.step(5).unwrap_err();
        let SimError::Unstable { time, substep, quantity, dof } = err.clone() else { panic!("{err:?}") };
        assert_eq!((substep, quantity, dof), (1, "qvel", 0), "{err:?}");
        // The bad state is the one the second substep started from: after 3 + 1 steps, not the
        // clock after MuJoCo's reset (which then finished that mj_step: one timestep).
        assert!((time - 4.0 * dt).abs() < 1e-12, "{err:?}");
        assert!((data.time() - dt).abs() < 1e-12, "the reset set the clock back: {}", data.time());
        assert!(err.to_string().contains("t = 0.008000 s"), "{err}");
    }

    #[test]
    fn unstable_qpos_names_a_qpos_index() {
        let model = Arc::new(Model::from_xml_str(BALL).unwrap());
        let mut data = Data::new(model).unwrap();
        data.qpos_mut()[3] = f64::NAN; // the free joint's quaternion: qpos index 3, not a DOF
        let err = data.step(1).unwrap_err();
        assert!(matches!(err, SimError::Unstable { substep: 0, quantity: "qpos", dof: 3, .. }), "{err:?}");
        assert!(err.to_string().contains("in qpos at qpos index 3"), "{err}");
    }

    #[test]
    fn state_round_trip_and_shape_errors() {
        let model = Arc::new(Model::from_xml_str(BALL).unwrap());
        assert_eq!((model.nq(), model.nv(), model.nu()), (7, 6, 0));
        let mut data = Data::new(model.clone()).unwrap();
        data.step(50).unwrap();
        let snapshot = data.clone();
        data.step(50).unwrap();
        let mut replay = snapshot.clone();
        replay.step(50).unwrap();
        assert_eq!(replay.qpos(), data.qpos());
        assert_eq!(data.set_state(&[0.0; 3], &[0.0; 6]), Err(SimError::Shape { what: "qpos", expected: 7, got: 3 }));
        data.reset().unwrap();
        assert_eq!(data.qpos(), model.qpos0());
        assert_eq!(data.time(), 0.0);
    }

    #[test]
    fn data_steps_on_other_threads() {
        let model = Arc::new(Model::from_xml_str(BALL).unwrap());
        let heights: Vec<f64> = std::thread::scope(|s| {
            let handles: Vec<_> = (0..2)
                .map(|_| {
                    let mut data = Data::new(model.clone()).unwrap();
                    s.spawn(move || {
                        data.step(100).unwrap();
                        data.qpos()[2]
                    })
                })
                .collect();
            handles.into_iter().map(|h| h.join().unwrap()).collect()
        });
        assert_eq!(heights[0], heights[1]);
    }
}
