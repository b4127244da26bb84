//! Finds MuJoCo 2.2.2 and links it.
//!
//! Search order (the first that has `mujoco/mujoco.h` wins):
//! 1. `MUJOCO_INCLUDE_DIR` and `MUJOCO_LIB_DIR`, when both are set;
//! 2. `MUJOCO_DIR` (a MuJoCo release or install prefix: `include/` and `lib/` below it);
//! 3. Debian's `libmujoco-dev` (`/usr/include`, `/usr/lib/<multiarch>`), then `/usr/local`.
//!
//! The include directory is passed on to dependent build scripts as `DEP_MUJOCO_INCLUDE`
//! (because of `links = "mujoco"`), so a crate that compiles C against MuJoCo uses the
//! very headers these bindings were checked against.
//!
//! With the `bindgen` feature the bindings are generated afresh into `OUT_DIR`; setting
//! `MUJOCO_SYS_WRITE_BINDINGS=1` as well overwrites the committed `src/bindings.rs`.

use std::env;
use std::path::{Path, PathBuf};

/// The MuJoCo release these bindings are for (`mjVERSION_HEADER`).
const REQUIRED_VERSION: &str = "222";

fn main() {
    for var in ["MUJOCO_DIR", "MUJOCO_INCLUDE_DIR", "MUJOCO_LIB_DIR", "MUJOCO_SYS_WRITE_BINDINGS"] {
        println!("cargo:rerun-if-env-changed={var}");
    }
    println!("cargo:rerun-if-changed=wrapper.h");
    println!("cargo:rerun-if-changed=build.rs");

    let (include, lib) = match locate() {
        Ok(found) => found,
        Err(message) => fail(&message),
    };
    if let Err(message) = check_header_version(&include) {
        fail(&message);
    }
    println!("cargo:rustc-link-search=native={}", lib.display());
    println!("cargo:rustc-link-lib=dylib=mujoco");
    // A MuJoCo outside the loader's default path also needs to be found at run time.
    if !is_system_dir(&lib) {
        println!("cargo:rustc-link-arg=-Wl,-rpath,{}", lib.display());
    }
    println!("cargo:include={}", include.display());
    println!("cargo:lib={}", lib.display());

    #[cfg(feature = "bindgen")]
    generate::bindings(&include);
}

fn fail(message: &str) -> ! {
    eprintln!("\nerror: mujoco-sys: {message}\n");
    std::process::exit(1);
}

fn is_system_dir(dir: &Path) -> bool {
    dir.starts_with("/usr/lib") || dir.starts_with("/lib")
}

fn multiarch_lib_dirs(prefix: &Path) -> Vec<PathBuf> {
    let arch = env::var("CARGO_CFG_TARGET_ARCH").unwrap_or_default();
    let triple = match arch.as_str() {
        "x86_64" => "x86_64-linux-gnu",
        "aarch64" => "aarch64-linux-gnu",
        other => other,
    };
    vec![prefix.join("lib").join(triple), prefix.join("lib64"), prefix.join("lib")]
}

fn has_library(dir: &Path) -> bool {
    ["libmujoco.so", "libmujoco.dylib", "mujoco.lib"].iter().any(|f| dir.join(f).exists())
        || std::fs::read_dir(dir)
            .map(|entries| entries.flatten().any(|e| e.file_name().to_string_lossy().starts_with("libmujoco.so")))
            .unwrap_or(false)
}

fn locate() -> Result<(PathBuf, PathBuf), String> {
    let install_hint = "On Debian 12 run `scripts/setup-system.sh` (installs `libmujoco-dev` 2.2.2), \
         or point MUJOCO_DIR at a MuJoCo 2.2.2 prefix (with include/mujoco/mujoco.h and lib/libmujoco.so), \
         or set both MUJOCO_INCLUDE_DIR and MUJOCO_LIB_DIR.";
    if let (Ok(inc), Ok(lib)) = (env::var("MUJOCO_INCLUDE_DIR"), env::var("MUJOCO_LIB_DIR")) {
        let (inc, lib) = (PathBuf::from(inc), PathBuf::from(lib));
        if !inc.join("mujoco/mujoco.h").exists() {
            return Err(format!("MUJOCO_INCLUDE_DIR={} has no mujoco/mujoco.h. {install_hint}", inc.display()));
        }
        if !has_library(&lib) {
            return Err(format!("MUJOCO_LIB_DIR={} has no libmujoco.so. {install_hint}", lib.display()));
        }
        return Ok((inc, lib));
    }
    let prefixes: Vec<PathBuf> = match env::var("MUJOCO_DIR") {
        Ok(dir) => vec![PathBuf::from(dir)],
        Err(_) => vec![PathBuf::from("/usr"), PathBuf::from("/usr/local")],
    };
    for prefix in &prefixes {
        let inc = prefix.join("include");
        if !inc.join("mujoco/mujoco.h").exists() {
            continue;
        }
        if let Some(lib) = multiarch_lib_dirs(prefix).into_iter().find(|d| has_library(d)) {
            return Ok((inc, lib));
        }
        return Err(format!(
            "found {} but no libmujoco.so under {}/lib. {install_hint}",
            inc.join("mujoco/mujoco.h").display(),
            prefix.display()
        ));
    }
    let searched: Vec<String> =
        prefixes.iter().map(|p| p.join("include/mujoco/mujoco.h").display().to_string()).collect();
    Err(format!("MuJoCo headers not found (looked for {}). {install_hint}", searched.join(", ")))
}

/// Refuses headers of another MuJoCo release: the bindings' struct layouts are 2.2.2's.
fn check_header_version(include: &Path) -> Result<(), String> {
    let header = include.join("mujoco/mujoco.h");
    let text = std::fs::read_to_string(&header).map_err(|e| format!("cannot read {}: {e}", header.display()))?;
    let version = text
        .lines()
        .find_map(|l| l.trim().strip_prefix("#define mjVERSION_HEADER").map(|v| v.trim().to_string()))
        .ok_or_else(|| format!("{} has no mjVERSION_HEADER", header.display()))?;
    if version != REQUIRED_VERSION {
        return Err(format!(
            "{} is MuJoCo version {version}, but these bindings are for 2.2.2 ({REQUIRED_VERSION}). \
             Install Debian's libmujoco-dev 2.2.2 or point MUJOCO_DIR at a 2.2.2 install.",
            header.display()
        ));
    }
    Ok(())
}

#[cfg(feature = "bindgen")]
mod generate {
    use std::env;
    use std::path::{Path, PathBuf};

    pub fn bindings(include: &Path) {
        let generated = bindgen::Builder::default()
            .header("wrapper.h")
            .clang_arg(format!("-I{}", include.display()))
            // The public C API: engine (mj_), utilities (mju_), visualisation (mjv_),
            // rendering (mjr_) and UI (mjui_), with every mj* type and constant.
            .allowlist_function("mj_.*|mju_.*|mjv_.*|mjr_.*|mjui_.*")
            .allowlist_type("mj.*")
            .allowlist_var("mj.*|mju_.*")
            // Enums as newtypes with associated constants: `mjtJoint::mjJNT_FREE`. A newtype
            // stays sound when C hands back a value the Rust side does not know.
            .newtype_enum("mjt.*")
            .prepend_enum_name(false)
            .derive_default(true)
            .derive_debug(true)
            .layout_tests(true)
            .generate_comments(true)
            .formatter(bindgen::Formatter::Prettyplease)
            .generate()
            .unwrap_or_else(|e| super::fail(&format!("bindgen failed on wrapper.h: {e}")));
        let out = PathBuf::from(env::var("OUT_DIR").expect("cargo sets OUT_DIR")).join("bindings.rs");
        generated.write_to_file(&out).unwrap_or_else(|e| super::fail(&format!("cannot write {}: {e}", out.display())));
        if env::var("MUJOCO_SYS_WRITE_BINDINGS").as_deref() == Ok("1") {
            let committed =
                PathBuf::from(env::var("CARGO_MANIFEST_DIR").expect("cargo sets it")).join("src/bindings.rs");
            std::fs::copy(&out, &committed)
                .unwrap_or_else(|e| super::fail(&format!("cannot write {}: {e}", committed.display())));
        }
    }
}
