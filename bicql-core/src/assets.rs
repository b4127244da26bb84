//! The shipped assets: each task's expert and medium policies with their measured returns
//! (`assets/policies/<task>/`) and the kept exploit policies of the reward audit
//! (`assets/audit/<task>/`), 5 MB in all.
//!
//! They are compiled into the library, so a binary installed anywhere (`cargo install --path
//! bicql-cli`) or another crate that depends on bicql-core has them without a checkout or an
//! environment variable. The learners read policies from folders, so on first use the
//! embedded files are written once into a content-addressed cache folder
//! (`$BICQL_CACHE`, else `$XDG_CACHE_HOME/bicql`, else `~/.cache/bicql`; never the working
//! directory): the folder is filled under a temporary name and renamed into place, so a killed
//! process or two processes at once leave either no folder or a complete one. Setting
//! `BICQL_ASSETS=DIR` uses `DIR/policies/<task>` and `DIR/audit/<task>` instead (a folder
//! of one's own experts, or an empty one to see what happens without any).
//!
//! The build script re-embeds when a file under `assets/` changes, so an expert shipped with
//! `bicql experts --out assets/policies/<task>` is in the next build.
//!
//! ```no_run
//! use bicql_core::{assets, experts::load_returns};
//! use bicql_envs::Task;
//! let returns = load_returns(&assets::policies_dir(Task::Hopper)?)?;
//! println!("the shipped Hopper expert returns {:.1}", returns.expert.mean_return);
//! # Ok::<(), Box<dyn std::error::Error>>(())
//! ```

use bicql_envs::Task;
use include_dir::{include_dir, Dir};
use std::path::{Path, PathBuf};
use thiserror::Error;

static POLICIES: Dir<'static> = include_dir!("$CARGO_MANIFEST_DIR/../assets/policies");
static AUDIT: Dir<'static> = include_dir!("$CARGO_MANIFEST_DIR/../assets/audit");

/// Why the shipped assets could not be made available.
#[derive(Debug, Error)]
pub enum AssetsError {
    /// The cache folder could not be created or filled, or the filled folder not renamed into
    /// place.
    #[error(
        "cannot write the shipped assets into the cache folder {path} ({source}); \
         set BICQL_CACHE to a writable folder, or BICQL_ASSETS to a folder holding policies/ and audit/"
    )]
    Cache {
        /// The folder that could not be written: the cache folder, or the content-addressed
        /// folder in it.
        path: PathBuf,
        /// The I/O error.
        #[source]
        source: std::io::Error,
    },
}

/// The shipped policies of `task` (`expert/`, `medium/`, `returns.json`), or
/// `$BICQL_ASSETS/policies/<task>` when that is set.
pub fn policies_dir(task: Task) -> Result<PathBuf, AssetsError> {
    Ok(root()?.join("policies").join(task.name()))
}

/// The kept policies of `task` that exploited earlier rewards (`bank.json` and one folder per
/// policy), or `$BICQL_ASSETS/audit/<task>` when that is set.
pub fn audit_dir(task: Task) -> Result<PathBuf, AssetsError> {
    Ok(root()?.join("audit").join(task.name()))
}

/// The folder holding `policies/` and `audit/`: `$BICQL_ASSETS`, or the embedded copy in the cache.
pub fn root() -> Result<PathBuf, AssetsError> {
    if let Some(dir) = std::env::var_os("BICQL_ASSETS") {
        return Ok(PathBuf::from(dir));
    }
    materialise(&cache_dir())
}

/// `$BICQL_CACHE`, else `$XDG_CACHE_HOME/bicql`, else `$HOME/.cache/bicql`, else a folder in the
/// system's temporary directory.
fn cache_dir() -> PathBuf {
    let var = |name: &str| std::env::var_os(name).filter(|v| !v.is_empty()).map(PathBuf::from);
    var("BICQL_CACHE")
        .or_else(|| var("XDG_CACHE_HOME").map(|d| d.join("bicql")))
        .or_else(|| var("HOME").map(|d| d.join(".cache").join("bicql")))
        .unwrap_or_else(|| std::env::temp_dir().join("bicql-cache"))
}

/// The embedded assets written under `cache/<content hash>/assets`, once.
fn materialise(cache: &Path) -> Result<PathBuf, AssetsError> {
    let sets = [("policies", &POLICIES), ("audit", &AUDIT)];
    let mut files = Vec::new();
    for (name, dir) in sets {
        collect(dir, &mut |file| files.push((Path::new(name).join(file.path()), file.contents())));
    }
    let version = format!("assets-{:016x}", content_hash(&files));
    let home = cache.join(&version);
    let root = home.join("assets");
    if home.join(COMPLETE).exists() {
        return Ok(root);
    }
    let cache_error = |path: &Path| {
        let path = path.to_path_buf();
        move |source| AssetsError::Cache { path, source }
    };
    std::fs::create_dir_all(cache).map_err(cache_error(cache))?;
    let staging = cache.join(format!(".{version}.tmp-{}", std::process::id()));
    let fill = || -> std::io::Result<()> {
        for (path, bytes) in &files {
            let target = staging.join("assets").join(path);
            std::fs::create_dir_all(target.parent().expect("a file path has a parent"))?;
            std::fs::write(&target, bytes)?;
        }
        std::fs::write(staging.join(COMPLETE), b"")
    };
    let filled = fill();
    let placed = filled.and_then(|()| std::fs::rename(&staging, &home));
    if let Err(e) = placed {
        let _ = std::fs::remove_dir_all(&staging);
        // Another process may have placed the same content first: that copy is as good.
        if !home.join(COMPLETE).exists() {
            return Err(cache_error(&home)(e));
        }
    }
    Ok(root)
}

/// Marks a cache folder whose every file was written.
const COMPLETE: &str = ".complete";

fn collect<'a>(dir: &'a Dir<'a>, each: &mut dyn FnMut(&'a include_dir::File<'a>)) {
    for file in dir.files() {
        each(file);
    }
    for sub in dir.dirs() {
        collect(sub, each);
    }
}

/// FNV-1a over every file's path, length and bytes (in a fixed order): a new set of assets
/// gets a folder of its own, so binaries of different versions never share one.
fn content_hash(files: &[(PathBuf, &[u8])]) -> u64 {
    let mut sorted: Vec<_> = files.iter().collect();
    sorted.sort_by(|a, b| a.0.cmp(&b.0));
    let mut h: u64 = 0xcbf2_9ce4_8422_2325;
    let mut eat = |bytes: &[u8]| {
        for &b in bytes {
            h ^= u64::from(b);
            h = h.wrapping_mul(0x0100_0000_01b3);
        }
    };
    for (path, bytes) in sorted {
        eat(path.to_string_lossy().as_bytes());
        eat(&(bytes.len() as u64).to_le_bytes());
        eat(bytes);
    }
    h
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_embedded_assets_are_written_once_and_equal_the_shipped_files() {
        let cache = std::env::temp_dir().join(format!("bicql-assets-test-{}", std::process::id()));
        let root = materialise(&cache).unwrap();
        let shipped = Path::new(env!("CARGO_MANIFEST_DIR")).join("../assets");
        for task in Task::ALL {
            for file in ["returns.json", "expert/policy.json", "expert/policy.safetensors"] {
                let rel = Path::new("policies").join(task.name()).join(file);
                assert_eq!(std::fs::read(root.join(&rel)).unwrap(), std::fs::read(shipped.join(&rel)).unwrap());
            }
            assert!(root.join("audit").join(task.name()).join("bank.json").exists());
        }
        // A second call finds the complete folder and writes nothing.
        let marker = root.parent().unwrap().join(COMPLETE);
        let before = std::fs::metadata(&marker).unwrap().modified().unwrap();
        assert_eq!(materialise(&cache).unwrap(), root);
        assert_eq!(std::fs::metadata(&marker).unwrap().modified().unwrap(), before);
        // Nothing but the one content folder is left in the cache (no staging folders).
        assert_eq!(std::fs::read_dir(&cache).unwrap().count(), 1);
        std::fs::remove_dir_all(&cache).unwrap();
    }

    #[test]
    fn a_change_in_any_file_moves_the_content_hash() {
        let a = vec![(PathBuf::from("p/x"), &b"123"[..]), (PathBuf::from("p/y"), &b""[..])];
        let b = vec![(PathBuf::from("p/x"), &b"124"[..]), (PathBuf::from("p/y"), &b""[..])];
        let renamed = vec![(PathBuf::from("p/z"), &b"123"[..]), (PathBuf::from("p/y"), &b""[..])];
        let reordered = vec![(PathBuf::from("p/y"), &b""[..]), (PathBuf::from("p/x"), &b"123"[..])];
        assert_ne!(content_hash(&a), content_hash(&b));
        assert_ne!(content_hash(&a), content_hash(&renamed));
        assert_eq!(content_hash(&a), content_hash(&reordered));
    }

    #[test]
    fn an_unwritable_cache_is_a_clear_error() {
        let file = std::env::temp_dir().join(format!("bicql-assets-notadir-{}", std::process::id()));
        std::fs::write(&file, b"x").unwrap();
        let err = materialise(&file.join("cache")).unwrap_err().to_string();
        assert!(err.contains("BICQL_CACHE") && err.contains("bicql-assets-notadir"), "{err}");
        std::fs::remove_file(&file).unwrap();
    }
}
