//! Raw FFI bindings to MuJoCo 2.2.2, the release Debian 12 ships as `libmujoco-dev`.
//!
//! This crate holds the generated bindings and links `libmujoco`; nothing else. The safe
//! layer (RAII `Model`/`Data`, errors as values) lives in `bicql-envs::sim`.
//!
//! * The bindings cover the whole public API of `mujoco/mujoco.h`: every `mj_*`, `mju_*`,
//!   `mjv_*`, `mjr_*` and `mjui_*` function, every `mj*` struct (`mjModel`, `mjData`,
//!   `mjOption`, `mjVFS`, ...) and every enum, as a newtype with associated constants:
//!   `mjtJoint::mjJNT_FREE`, `mjtWarning::mjWARN_BADQACC`.
//! * `src/bindings.rs` is committed, so building needs no libclang. The `bindgen` feature
//!   regenerates it from the installed headers into `OUT_DIR`, and the test
//!   `committed_bindings_are_fresh` then checks the committed file equals the new one;
//!   `scripts/regenerate-bindings.sh` rewrites the committed file.
//! * The build script refuses headers other than 2.2.2's (`mjVERSION_HEADER == 222`).
//!   Check the library loaded at run time with [`mj_version`] against [`mjVERSION_HEADER`].
//!
//! Finding MuJoCo: Debian's paths by default; `MUJOCO_DIR` (an install prefix) or
//! `MUJOCO_INCLUDE_DIR` + `MUJOCO_LIB_DIR` override them. Dependent build scripts get
//! the include directory as `DEP_MUJOCO_INCLUDE`.
//!
//! ```
//! // The library linked at run time must be the release the bindings describe.
//! let version = unsafe { mujoco_sys::mj_version() };
//! assert_eq!(version, mujoco_sys::mjVERSION_HEADER as i32);
//! ```
#![warn(missing_docs)]

pub use bindings::*;

/// The generated bindings, re-exported at the crate root. bindgen copies MuJoCo's header
/// comments as they are, so the lints about names, documentation and doc markup are off here
/// (and only here).
#[allow(non_upper_case_globals, non_camel_case_types, non_snake_case)]
#[allow(clippy::all)]
#[allow(missing_docs)]
#[allow(rustdoc::broken_intra_doc_links, rustdoc::invalid_html_tags, rustdoc::bare_urls)]
mod bindings {
    #[cfg(not(feature = "bindgen"))]
    include!("bindings.rs");

    #[cfg(feature = "bindgen")]
    include!(concat!(env!("OUT_DIR"), "/bindings.rs"));
}

#[cfg(all(test, feature = "bindgen"))]
mod freshness {
    /// The committed bindings must be exactly what bindgen makes from the installed headers.
    #[test]
    fn committed_bindings_are_fresh() {
        let fresh = include_str!(concat!(env!("OUT_DIR"), "/bindings.rs"));
        let committed = include_str!("bindings.rs");
        assert!(
            fresh == committed,
            "src/bindings.rs differs from a fresh bindgen run on the installed headers; \
             run scripts/regenerate-bindings.sh and commit the result"
        );
    }
}
