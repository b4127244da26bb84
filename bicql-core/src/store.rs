//! Files that survive a kill: atomic writes, JSON, and safetensors tensor files.
//!
//! Every file bicql writes goes through [`write_atomic`]: the bytes go to a temporary file
//! beside the target, are flushed to disk, and the temporary is renamed over the target, so
//! a reader (or a resumed run) sees either the old file or the new one, never half of one.
//! Tensors are stored as safetensors (readable from Python with `safetensors.numpy.load_file`),
//! with string metadata in the file's header.
//!
//! A learner's output folder (its lock, `config.json`, its checkpoints, and the handshake that
//! decides whether a run starts afresh or resumes) is a [`RunFolder`].

use crate::nn::NamedTensor;
use serde::de::DeserializeOwned;
use serde::{Deserialize, Serialize};
use std::collections::{BTreeMap, HashMap};
use std::io::Write;
use std::path::{Path, PathBuf};
use thiserror::Error;

/// Why a file could not be written or read.
#[derive(Debug, Error)]
pub enum StoreError {
    /// The operating system refused a file operation (a missing file, no permission, a full disk).
    #[error("cannot {action} {path}")]
    Io {
        /// What was being done, as a verb phrase for the message: `read`, `write`, `create the
        /// folder`, `rename a temporary file onto`, ...
        action: &'static str,
        /// The file or folder acted on.
        path: PathBuf,
        /// The operating system's error.
        #[source]
        source: std::io::Error,
    },
    /// A file read as JSON is not JSON of the expected type (a missing or mistyped field, an
    /// unknown field where the type denies them), or a value could not be serialised as JSON.
    #[error("{path} is not valid JSON of the expected shape")]
    Json {
        /// The file read or to be written.
        path: PathBuf,
        /// serde's error, which names the field and the line.
        #[source]
        source: serde_json::Error,
    },
    /// A tensor file cannot be parsed or holds a tensor that is not f32, or a tensor to be saved
    /// has another number of values than its shape says.
    #[error("{path} is not a readable safetensors file: {message}")]
    Tensors {
        /// The safetensors file.
        path: PathBuf,
        /// What is wrong, naming the tensor where there is one.
        message: String,
    },
    /// A fresh start in a folder that already holds a run (its `config.json` and checkpoints).
    #[error("cannot start a new run in {dir}: it already holds a run; resume it (--resume) or choose another --out")]
    Occupied {
        /// The output folder.
        dir: PathBuf,
    },
    /// Another process holds the output folder's lock ([`OutputLock`]).
    #[error(
        "{dir} is in use by another bicql process{}; wait for it to finish, stop it, or choose another output folder",
        if holder.is_empty() { String::new() } else { format!(" (pid {holder})") }
    )]
    Busy {
        /// The locked output folder.
        dir: PathBuf,
        /// The holder's process id as written in the lock file (empty when it cannot be read).
        holder: String,
    },
}

fn io_error<'a>(action: &'static str, path: &'a Path) -> impl FnOnce(std::io::Error) -> StoreError + 'a {
    move |source| StoreError::Io { action, path: path.to_path_buf(), source }
}

/// An output folder held by one process: a run (SAC, BiCQL-ML, BC, `bicql run`) takes the lock
/// before it writes, so a second process started on the same `--out` stops with an error instead
/// of interleaving its logs and checkpoints with the first one's.
///
/// The lock is an advisory exclusive lock on `<dir>/.bicql.lock` (`flock` on Unix): the operating
/// system releases it when the process ends, however it ends (kill -9 included), so a killed run
/// never leaves a stale lock behind. The file holds the holder's process id, for the message.
///
/// ```
/// let dir = std::env::temp_dir().join(format!("bicql-lock-doc-{}", std::process::id()));
/// let held = bicql_core::store::OutputLock::acquire(&dir)?;
/// assert!(bicql_core::store::OutputLock::acquire(&dir).is_err()); // a second holder is refused
/// drop(held);
/// let _again = bicql_core::store::OutputLock::acquire(&dir)?;     // free once released
/// # std::fs::remove_dir_all(&dir).ok();
/// # Ok::<(), bicql_core::store::StoreError>(())
/// ```
#[derive(Debug)]
pub struct OutputLock {
    _file: std::fs::File,
}

impl OutputLock {
    /// The name of the lock file inside the output folder.
    pub const FILE_NAME: &'static str = ".bicql.lock";

    /// Creates `dir` if needed and locks it, or says which process holds it.
    pub fn acquire(dir: &Path) -> Result<OutputLock, StoreError> {
        std::fs::create_dir_all(dir).map_err(io_error("create the folder", dir))?;
        let path = dir.join(Self::FILE_NAME);
        let mut file = std::fs::OpenOptions::new()
            .read(true)
            .write(true)
            .create(true)
            .truncate(false)
            .open(&path)
            .map_err(io_error("open", &path))?;
        // A lock this process (or the one that started it, a sweep's coordinator) seems to hold
        // may be a copy: a child that another of its threads is starting (`std::process::Command`)
        // shares the open lock file until its `exec` closes it, so a lock just released can look
        // held for that moment. Such a holder is waited for briefly; a real one is still refused
        // after the wait.
        let ours = [std::process::id().to_string(), std::os::unix::process::parent_id().to_string()];
        let patience = std::time::Instant::now() + std::time::Duration::from_secs(2);
        loop {
            match file.try_lock() {
                Ok(()) => break,
                Err(std::fs::TryLockError::WouldBlock) => {
                    let holder = std::fs::read_to_string(&path).unwrap_or_default().trim().to_string();
                    if !ours.contains(&holder) || std::time::Instant::now() >= patience {
                        return Err(StoreError::Busy { dir: dir.to_path_buf(), holder });
                    }
                    std::thread::sleep(std::time::Duration::from_millis(5));
                }
                Err(std::fs::TryLockError::Error(source)) => {
                    return Err(StoreError::Io { action: "lock", path, source })
                }
            }
        }
        // Only the holder writes its id, so the text is never a mix of two.
        file.set_len(0).map_err(io_error("write", &path))?;
        file.write_all(format!("{}\n", std::process::id()).as_bytes()).map_err(io_error("write", &path))?;
        Ok(OutputLock { _file: file })
    }
}

/// Where an atomic write of `path` renames its temporary file to, and that temporary file's path.
///
/// The write replaces a regular file; through a symbolic link it replaces the file the link points
/// to (the link stays). Anything else at `path` — a folder, a device such as `/dev/null`, a FIFO, a
/// socket — is refused before anything is written, since renaming a file over it would destroy it.
/// Creates the parent folder if needed.
///
/// ```
/// let dir = std::env::temp_dir().join(format!("bicql-target-doc-{}", std::process::id()));
/// std::fs::create_dir_all(dir.join("sub"))?;
/// let refused = bicql_core::store::atomic_target(&dir.join("sub")).unwrap_err();
/// let why = std::error::Error::source(&refused).unwrap().to_string(); // "cannot write …: why"
/// assert!(why.contains("is a folder"), "{why}");
/// assert!(bicql_core::store::atomic_target(&dir.join("new.json")).is_ok());
/// # std::fs::remove_dir_all(&dir).ok();
/// # Ok::<(), std::io::Error>(())
/// ```
pub fn atomic_target(path: &Path) -> Result<(PathBuf, PathBuf), StoreError> {
    let refuse = |what: &str| StoreError::Io {
        action: "write",
        path: path.to_path_buf(),
        source: std::io::Error::other(format!(
            "it is {what}; bicql replaces an output by renaming a new file over it, so give the path of a file \
             (a new one, or a regular file to replace)"
        )),
    };
    let mut target = path.to_path_buf();
    if let Ok(meta) = std::fs::symlink_metadata(path) {
        if meta.file_type().is_symlink() {
            target = std::fs::canonicalize(path).map_err(io_error("follow the link", path))?;
        }
        let meta = std::fs::metadata(&target).map_err(io_error("read the metadata of", &target))?;
        if meta.is_dir() {
            return Err(refuse("a folder"));
        }
        if !meta.is_file() {
            return Err(refuse("not a regular file (a device, a FIFO or a socket)"));
        }
    }
    let parent = match target.parent() {
        Some(p) if !p.as_os_str().is_empty() => p.to_path_buf(),
        _ => PathBuf::from("."),
    };
    std::fs::create_dir_all(&parent).map_err(io_error("create the folder", &parent))?;
    let file_name = target.file_name().map(|n| n.to_string_lossy().into_owned()).unwrap_or_default();
    let temporary = parent.join(format!(".{file_name}.tmp-{}", std::process::id()));
    Ok((target, temporary))
}

/// Writes `bytes` to `path` atomically (temporary file, fsync, rename, fsync of the folder); what
/// may stand at `path` is [`atomic_target`]'s. Creates the parent folder if needed.
pub fn write_atomic(path: &Path, bytes: &[u8]) -> Result<(), StoreError> {
    let (path, temporary) = atomic_target(path)?;
    let path = path.as_path();
    let parent = temporary.parent().unwrap_or(Path::new(".")).to_path_buf();
    let result = (|| {
        let mut file = std::fs::File::create(&temporary).map_err(io_error("create", &temporary))?;
        file.write_all(bytes).map_err(io_error("write", &temporary))?;
        file.sync_all().map_err(io_error("flush", &temporary))?;
        std::fs::rename(&temporary, path).map_err(io_error("rename a temporary file onto", path))?;
        // The rename itself is durable once the folder is flushed (best effort: not every
        // file system lets a folder be opened for that).
        if let Ok(dir) = std::fs::File::open(&parent) {
            let _ = dir.sync_all();
        }
        Ok(())
    })();
    if result.is_err() {
        let _ = std::fs::remove_file(&temporary);
    }
    result
}

/// Refuses an output folder that exists and is not empty (or is not a folder), naming it and the
/// fix; a missing or empty folder passes. For outputs that are written whole and never over
/// anything (a derived reward folder: [`crate::reward::RewardModel::save_new`]).
pub fn ensure_new_folder(dir: &Path) -> Result<(), StoreError> {
    let refuse = |why: &str| StoreError::Io {
        action: "write the new folder",
        path: dir.to_path_buf(),
        source: std::io::Error::other(why.to_string()),
    };
    match std::fs::read_dir(dir).map(|mut entries| entries.next().is_some()) {
        Ok(true) => Err(refuse(
            "it exists and is not empty (an output is never written over another one, or over its own input); \
             choose a new --out or remove that folder first",
        )),
        Ok(false) => Ok(()),
        Err(e) if e.kind() == std::io::ErrorKind::NotFound => Ok(()),
        Err(_) if dir.exists() => Err(refuse("it exists and is not a folder; choose a new --out")),
        Err(source) => Err(StoreError::Io { action: "read", path: dir.to_path_buf(), source }),
    }
}

/// Writes `value` as pretty JSON, atomically.
pub fn write_json<T: Serialize>(path: &Path, value: &T) -> Result<(), StoreError> {
    let mut text = serde_json::to_vec_pretty(value).map_err(|source| StoreError::Json { path: path.into(), source })?;
    text.push(b'\n');
    write_atomic(path, &text)
}

/// Reads JSON of type `T`; the error names the file, and serde's message the field.
pub fn read_json<T: DeserializeOwned>(path: &Path) -> Result<T, StoreError> {
    let text = std::fs::read(path).map_err(io_error("read", path))?;
    serde_json::from_slice(&text).map_err(|source| StoreError::Json { path: path.into(), source })
}

/// Reads a configuration file: a JSON object of fields, each missing one at its default. Anything
/// else is refused (serde alone would read `[]` as every field at its default).
pub fn read_config<T: DeserializeOwned>(path: &Path) -> Result<T, StoreError> {
    let value: serde_json::Value = read_json(path)?;
    if !value.is_object() {
        return Err(StoreError::Json {
            path: path.into(),
            source: serde::de::Error::custom(format!(
                "expected a JSON object of configuration fields, e.g. {{\"seed\": 1}}, found {}",
                match value {
                    serde_json::Value::Array(_) => "an array",
                    serde_json::Value::Null => "null",
                    serde_json::Value::Bool(_) => "a boolean",
                    serde_json::Value::Number(_) => "a number",
                    _ => "a string",
                }
            )),
        });
    }
    serde_json::from_value(value).map_err(|source| StoreError::Json { path: path.into(), source })
}

/// Writes f32 tensors and string metadata as a safetensors file, atomically.
pub fn save_tensors(
    path: &Path,
    tensors: &[NamedTensor],
    metadata: &BTreeMap<String, String>,
) -> Result<(), StoreError> {
    let bad = |message: String| StoreError::Tensors { path: path.into(), message };
    let bytes: Vec<(String, Vec<u8>, Vec<usize>)> = tensors
        .iter()
        .map(|t| {
            let expected: usize = t.shape.iter().product();
            if expected != t.data.len() {
                return Err(bad(format!("tensor {} has {} values for shape {:?}", t.name, t.data.len(), t.shape)));
            }
            Ok((t.name.clone(), t.data.iter().flat_map(|x| x.to_le_bytes()).collect(), t.shape.clone()))
        })
        .collect::<Result<_, _>>()?;
    let views: Vec<(String, safetensors::tensor::TensorView<'_>)> = bytes
        .iter()
        .map(|(name, data, shape)| {
            safetensors::tensor::TensorView::new(safetensors::Dtype::F32, shape.clone(), data)
                .map(|view| (name.clone(), view))
                .map_err(|e| bad(format!("tensor {name}: {e}")))
        })
        .collect::<Result<_, _>>()?;
    let metadata: HashMap<String, String> = metadata.clone().into_iter().collect();
    let serialized =
        safetensors::serialize(views, Some(metadata)).map_err(|e| bad(format!("cannot serialise: {e}")))?;
    write_atomic(path, &serialized)
}

/// Reads every tensor of a safetensors file (f32 only) and its metadata.
pub fn load_tensors(path: &Path) -> Result<(Vec<NamedTensor>, BTreeMap<String, String>), StoreError> {
    let bad = |message: String| StoreError::Tensors { path: path.into(), message };
    let bytes = std::fs::read(path).map_err(io_error("read", path))?;
    let (_, header) = safetensors::SafeTensors::read_metadata(&bytes).map_err(|e| bad(e.to_string()))?;
    let metadata: BTreeMap<String, String> = header.metadata().clone().unwrap_or_default().into_iter().collect();
    let file = safetensors::SafeTensors::deserialize(&bytes).map_err(|e| bad(e.to_string()))?;
    let mut tensors = Vec::new();
    for (name, view) in file.tensors() {
        if view.dtype() != safetensors::Dtype::F32 {
            return Err(bad(format!("tensor {name} is {:?}; bicql stores f32 tensors", view.dtype())));
        }
        let data = view.data().chunks_exact(4).map(|c| f32::from_le_bytes([c[0], c[1], c[2], c[3]])).collect();
        tensors.push(NamedTensor { name, shape: view.shape().to_vec(), data });
    }
    tensors.sort_by(|a, b| a.name.cmp(&b.name));
    Ok((tensors, metadata))
}

/// [`load_tensors`] for a model's weights (a policy, a reward, its support or shaping, a critic):
/// a value that is NaN or infinite is refused, naming the tensor, since a network with one pays or
/// acts NaN everywhere it reaches and nothing downstream could say why.
pub fn load_finite_tensors(path: &Path) -> Result<(Vec<NamedTensor>, BTreeMap<String, String>), StoreError> {
    let (tensors, metadata) = load_tensors(path)?;
    for t in &tensors {
        if let Some(i) = t.data.iter().position(|x| !x.is_finite()) {
            return Err(StoreError::Tensors {
                path: path.into(),
                message: format!(
                    "tensor {} holds {} at index {i} (of {}): the file is corrupt or was written by a diverged run",
                    t.name,
                    t.data[i],
                    t.data.len()
                ),
            });
        }
    }
    Ok((tensors, metadata))
}

/// A folder of checkpoints, `step_*/{tensors.safetensors, state.json}`, with a `LATEST` pointer
/// that is replaced atomically once a new checkpoint is complete; older ones are then removed.
/// A run killed at any moment finds the last complete checkpoint.
#[derive(Debug, Clone)]
pub struct Checkpoints {
    root: PathBuf,
}

impl Checkpoints {
    /// Checkpoints kept in `root`.
    pub fn new(root: impl Into<PathBuf>) -> Checkpoints {
        Checkpoints { root: root.into() }
    }

    /// The latest complete checkpoint, if any.
    pub fn latest(&self) -> Result<Option<PathBuf>, StoreError> {
        let pointer = self.root.join("LATEST");
        match std::fs::read_to_string(&pointer) {
            Ok(name) => Ok(Some(self.root.join(name.trim()))),
            Err(e) if e.kind() == std::io::ErrorKind::NotFound => Ok(None),
            Err(source) => Err(StoreError::Io { action: "read", path: pointer, source }),
        }
    }

    /// The step of the latest complete checkpoint (None: none yet, or a pointer it cannot read).
    pub fn latest_step(&self) -> Option<u64> {
        let latest = self.latest().ok()??;
        latest.file_name()?.to_str()?.strip_prefix("step_")?.parse().ok()
    }

    /// Writes checkpoint `step_{step}` and makes it the latest.
    pub fn save<T: Serialize>(
        &self,
        step: u64,
        tensors: &[NamedTensor],
        metadata: &BTreeMap<String, String>,
        state: &T,
    ) -> Result<PathBuf, StoreError> {
        let name = format!("step_{step:010}");
        let dir = self.root.join(&name);
        save_tensors(&dir.join("tensors.safetensors"), tensors, metadata)?;
        write_json(&dir.join("state.json"), state)?;
        write_atomic(&self.root.join("LATEST"), name.as_bytes())?;
        if let Ok(entries) = std::fs::read_dir(&self.root) {
            for entry in entries.flatten() {
                let file_name = entry.file_name().to_string_lossy().into_owned();
                if file_name.starts_with("step_") && file_name != name {
                    let _ = std::fs::remove_dir_all(entry.path());
                }
            }
        }
        Ok(dir)
    }
}

/// Appends `line` and a newline to the text file `path` (a CSV or JSON-lines log), writing
/// `header` as the first line when the file does not exist yet.
pub fn append_line(path: &Path, header: Option<&str>, line: &str) -> Result<(), StoreError> {
    let io = |source| StoreError::Io { action: "append to", path: path.to_path_buf(), source };
    let mut text = String::new();
    if let Some(header) = header.filter(|_| !path.exists()) {
        text.push_str(header);
        text.push('\n');
    }
    text.push_str(line);
    text.push('\n');
    let mut file = std::fs::OpenOptions::new().create(true).append(true).open(path).map_err(io)?;
    file.write_all(text.as_bytes()).map_err(io)
}

/// Why a run folder could not be opened: a file could not be read or written, or the start
/// was refused (a resume of another run or layout, or a fresh start over an existing run).
#[derive(Debug, Error)]
pub enum OpenError {
    /// The lock, `config.json` or the checkpoint could not be taken, read or written.
    #[error(transparent)]
    Store(#[from] StoreError),
    /// The resume was refused: no checkpoint, one of another checkpoint format or of another
    /// configuration. (A fresh start over an existing run is [`StoreError::Occupied`].)
    #[error("cannot resume from {dir}: {why}")]
    Refused {
        /// The output folder, or the checkpoint's folder (`checkpoints/step_*`).
        dir: PathBuf,
        /// Why, and what to do instead.
        why: String,
    },
}

/// What a learner's checkpoints are, for [`RunFolder::open`]: who wrote them, in which layout,
/// and the one configuration field a resume may change (the length of the run).
#[derive(Debug)]
pub struct CheckpointKind<C> {
    /// The learner's name, as in the tensors' metadata `bicql {learner} checkpoint v{format}`.
    pub learner: &'static str,
    /// The version of the learner's checkpoint layout; a checkpoint of another one is refused.
    pub format: u32,
    /// The configuration field a resume may change, by name (for the refusal).
    pub may_change: &'static str,
    /// Sets that field of the saved configuration (the first) to the requested one's.
    pub adopt: fn(&mut C, &C),
}

/// How a run starts: afresh (`config.json` just written) or from its latest checkpoint.
#[derive(Debug)]
pub enum Start<L, S> {
    /// No checkpoint was read: the learner and the loop start from their initial state.
    Fresh,
    /// The latest checkpoint, checked against the run's format and configuration.
    Resume(Saved<L, S>),
}

/// A checkpoint read back by [`RunFolder::open`].
#[derive(Debug)]
pub struct Saved<L, S> {
    /// The checkpoint's folder (`checkpoints/step_*`), for the learner's own refusals.
    pub dir: PathBuf,
    /// Every tensor of the checkpoint.
    pub tensors: Vec<NamedTensor>,
    /// The learner's part of `state.json` (optimiser moments, counters).
    pub learner: L,
    /// The training loop's part of `state.json` (step, random streams, history).
    pub state: S,
}

/// The format number and configuration every `state.json` begins with.
#[derive(Serialize)]
struct StateFile<'a, C, L, S> {
    format: u32,
    config: &'a C,
    #[serde(flatten)]
    learner: &'a L,
    #[serde(flatten)]
    state: &'a S,
}

#[derive(Deserialize)]
struct SavedFormat {
    format: u32,
}

#[derive(Deserialize)]
struct SavedConfig<C> {
    config: C,
}

/// A learner's output folder, held for the run: the lock ([`OutputLock`]), `config.json`, and
/// the checkpoints, whose `state.json` is one flat object: `format`, `config`, then the fields of
/// the learner's state and of the loop's state (each part is read back on its own, so neither
/// may deny the other's fields).
///
/// ```
/// use bicql_core::store::{CheckpointKind, RunFolder, Start};
/// use serde::{Deserialize, Serialize};
/// #[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
/// struct Config { steps: u64, lr: f64 }
/// #[derive(Debug, Serialize, Deserialize)]
/// struct Learned { updates: u64 } // the learner's part of state.json
/// #[derive(Debug, Serialize, Deserialize)]
/// struct Loop { step: u64 } // the loop's part
/// const KIND: CheckpointKind<Config> =
///     CheckpointKind { learner: "Toy", format: 1, may_change: "steps", adopt: |saved, now| saved.steps = now.steps };
/// let out = std::env::temp_dir().join(format!("bicql-run-folder-doc-{}", std::process::id()));
/// let config = Config { steps: 10, lr: 0.1 };
/// let open = |resume, config: &Config| RunFolder::open::<Learned, Loop>(&out, resume, KIND, config, &"a toy run");
/// let (folder, start) = open(false, &config)?;
/// assert!(matches!(start, Start::Fresh) && out.join("config.json").exists());
/// folder.save(5, &[], &Learned { updates: 4 }, &Loop { step: 5 })?;
/// drop(folder); // the run ends (or is killed)
/// assert!(open(false, &config).unwrap_err().to_string().contains("already holds a run"));
/// let (_folder, start) = open(true, &Config { steps: 20, ..config.clone() })?; // a longer run may resume
/// let Start::Resume(saved) = start else { panic!("a checkpoint was saved") };
/// assert_eq!((saved.learner.updates, saved.state.step), (4, 5));
/// drop(_folder);
/// let refused = open(true, &Config { lr: 0.2, ..config }).unwrap_err();
/// assert!(refused.to_string().contains("the configuration differs"), "{refused}");
/// # std::fs::remove_dir_all(&out).ok();
/// # Ok::<(), bicql_core::store::OpenError>(())
/// ```
#[derive(Debug)]
pub struct RunFolder<C> {
    dir: PathBuf,
    kind: CheckpointKind<C>,
    config: C,
    checkpoints: Checkpoints,
    _lock: OutputLock,
}

impl<C: Clone + PartialEq + Serialize + DeserializeOwned> RunFolder<C> {
    /// Locks `out` and starts the run there: with `resume`, from the latest checkpoint, refused
    /// when there is none, when its format is not `kind.format`, or when its configuration
    /// differs from `config` in more than `kind.may_change`; without, afresh, refused when the
    /// folder already holds a checkpoint, writing `description` (which names the configuration)
    /// as `config.json`.
    pub fn open<L: DeserializeOwned, S: DeserializeOwned>(
        out: &Path,
        resume: bool,
        kind: CheckpointKind<C>,
        config: &C,
        description: &impl Serialize,
    ) -> Result<(RunFolder<C>, Start<L, S>), OpenError> {
        let lock = OutputLock::acquire(out)?;
        let checkpoints = Checkpoints::new(out.join("checkpoints"));
        let start = match (resume, checkpoints.latest()?) {
            (true, Some(dir)) => {
                let (saved, lengthened) = read_checkpoint(dir, &kind, config)?;
                // A resume that changed the run's length: config.json says what the run is now.
                if lengthened {
                    write_json(&out.join("config.json"), description)?;
                }
                Start::Resume(saved)
            }
            (true, None) => {
                return Err(OpenError::Refused {
                    dir: out.into(),
                    why: "it holds no checkpoint (checkpoints/LATEST): the run stopped before its first one; give \
                          the same command without --resume to start it afresh"
                        .into(),
                })
            }
            (false, Some(_)) => return Err(OpenError::Store(StoreError::Occupied { dir: out.into() })),
            (false, None) => {
                write_json(&out.join("config.json"), description)?;
                Start::Fresh
            }
        };
        let folder = RunFolder { dir: out.into(), kind, config: config.clone(), checkpoints, _lock: lock };
        Ok((folder, start))
    }

    /// The output folder.
    pub fn dir(&self) -> &Path {
        &self.dir
    }

    /// The latest complete checkpoint, if any.
    pub fn latest_checkpoint(&self) -> Result<Option<PathBuf>, StoreError> {
        self.checkpoints.latest()
    }

    /// Writes checkpoint `step`: `tensors`, and `state.json` with the format, the configuration
    /// and the fields of `learner` and `state` (both must serialise as objects, with no field in
    /// common).
    pub fn save<L: Serialize, S: Serialize>(
        &self,
        step: u64,
        tensors: &[NamedTensor],
        learner: &L,
        state: &S,
    ) -> Result<PathBuf, StoreError> {
        let CheckpointKind { learner: name, format, .. } = self.kind;
        let metadata = BTreeMap::from([("format".to_string(), format!("bicql {name} checkpoint v{format}"))]);
        let file = StateFile { format, config: &self.config, learner, state };
        self.checkpoints.save(step, tensors, &metadata, &file)
    }
}

/// Reads the checkpoint in `dir` after checking its format and configuration; true beside it
/// when the configuration's `may_change` field differs from the checkpoint's.
fn read_checkpoint<C: Clone + PartialEq + DeserializeOwned, L: DeserializeOwned, S: DeserializeOwned>(
    dir: PathBuf,
    kind: &CheckpointKind<C>,
    config: &C,
) -> Result<(Saved<L, S>, bool), OpenError> {
    let refuse = |why: String| OpenError::Refused { dir: dir.clone(), why };
    let path = dir.join("state.json");
    let text = std::fs::read(&path).map_err(io_error("read", &path))?;
    let SavedFormat { format } = parse(&path, &text)?;
    if format != kind.format {
        return Err(refuse(format!("checkpoint format {format} (this bicql reads {})", kind.format)));
    }
    let SavedConfig { config: mut saved }: SavedConfig<C> = parse(&path, &text)?;
    let as_saved = saved.clone();
    (kind.adopt)(&mut saved, config);
    if &saved != config {
        return Err(refuse(format!(
            "the configuration differs from the run's (only {} may change on resume)",
            kind.may_change
        )));
    }
    let (learner, state) = (parse(&path, &text)?, parse(&path, &text)?);
    let (tensors, _) = load_tensors(&dir.join("tensors.safetensors"))?;
    Ok((Saved { dir, tensors, learner, state }, as_saved != *config))
}

/// One part of a JSON file's text (the fields of `T`; the others are skipped).
fn parse<T: DeserializeOwned>(path: &Path, text: &[u8]) -> Result<T, StoreError> {
    serde_json::from_slice(text).map_err(|source| StoreError::Json { path: path.into(), source })
}

/// Whether the output folder `out` holds a run: a complete checkpoint.
pub fn holds_run(out: &Path) -> Result<bool, StoreError> {
    Ok(Checkpoints::new(out.join("checkpoints")).latest()?.is_some())
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::os::unix::fs::FileTypeExt;

    fn scratch(name: &str) -> PathBuf {
        let dir = std::env::temp_dir().join(format!("bicql-store-{}-{name}", std::process::id()));
        let _ = std::fs::remove_dir_all(&dir);
        dir
    }

    #[test]
    fn atomic_write_refuses_what_a_rename_would_destroy_and_writes_through_links() {
        let dir = scratch("targets");
        std::fs::create_dir_all(dir.join("folder")).unwrap();
        let err = write_atomic(&dir.join("folder"), b"x").unwrap_err();
        assert!(format!("{err}: {}", std::error::Error::source(&err).unwrap()).contains("is a folder"), "{err}");
        assert!(dir.join("folder").is_dir());
        // A FIFO stands for any non-regular file (a device such as /dev/null among them).
        let fifo = dir.join("fifo");
        assert!(std::process::Command::new("mkfifo").arg(&fifo).status().unwrap().success());
        let err = write_atomic(&fifo, b"x").unwrap_err();
        assert!(std::error::Error::source(&err).unwrap().to_string().contains("not a regular file"), "{err}");
        assert!(std::fs::symlink_metadata(&fifo).unwrap().file_type().is_fifo());
        // Through a link: the file it points to is replaced, the link stays a link.
        let target = dir.join("target.json");
        write_atomic(&target, b"old").unwrap();
        let link = dir.join("link.json");
        std::os::unix::fs::symlink(&target, &link).unwrap();
        write_atomic(&link, b"new").unwrap();
        assert!(std::fs::symlink_metadata(&link).unwrap().file_type().is_symlink());
        assert_eq!(std::fs::read(&target).unwrap(), b"new");
        let names: Vec<String> =
            std::fs::read_dir(&dir).unwrap().map(|e| e.unwrap().file_name().to_string_lossy().into_owned()).collect();
        assert!(names.iter().all(|n| !n.contains(".tmp-")), "{names:?}");
        std::fs::remove_dir_all(&dir).unwrap();
    }

    #[test]
    fn a_new_folder_is_missing_or_empty() {
        let dir = scratch("new-folder");
        assert!(ensure_new_folder(&dir).is_ok());
        std::fs::create_dir_all(&dir).unwrap();
        assert!(ensure_new_folder(&dir).is_ok());
        write_atomic(&dir.join("reward.json"), b"{}").unwrap();
        let err = ensure_new_folder(&dir).unwrap_err();
        assert!(std::error::Error::source(&err).unwrap().to_string().contains("exists and is not empty"), "{err}");
        let err = ensure_new_folder(&dir.join("reward.json")).unwrap_err();
        assert!(std::error::Error::source(&err).unwrap().to_string().contains("not a folder"), "{err}");
        std::fs::remove_dir_all(&dir).unwrap();
    }

    #[test]
    fn atomic_write_replaces_and_leaves_no_temporary() {
        let dir = scratch("atomic");
        let path = dir.join("sub/file.json");
        write_json(&path, &vec![1, 2, 3]).unwrap();
        write_json(&path, &vec![4, 5]).unwrap();
        let back: Vec<i32> = read_json(&path).unwrap();
        assert_eq!(back, vec![4, 5]);
        let names: Vec<_> = std::fs::read_dir(dir.join("sub")).unwrap().map(|e| e.unwrap().file_name()).collect();
        assert_eq!(names, vec![std::ffi::OsString::from("file.json")]);
        std::fs::remove_dir_all(&dir).unwrap();
    }

    #[test]
    fn tensors_round_trip_with_metadata() {
        let dir = scratch("tensors");
        let path = dir.join("net.safetensors");
        let tensors = vec![
            NamedTensor {
                name: "a.weight".into(),
                shape: vec![2, 3],
                data: vec![1.0, -2.0, 3.5, 0.0, 1e-30, f32::MAX],
            },
            NamedTensor { name: "a.bias".into(), shape: vec![2], data: vec![0.25, -0.5] },
        ];
        let metadata = BTreeMap::from([("task".to_string(), "hopper".to_string())]);
        save_tensors(&path, &tensors, &metadata).unwrap();
        let (back, meta) = load_tensors(&path).unwrap();
        assert_eq!(meta, metadata);
        assert_eq!(back, vec![tensors[1].clone(), tensors[0].clone()]);
        std::fs::remove_dir_all(&dir).unwrap();
    }

    #[test]
    fn a_run_folder_refuses_a_resume_without_a_checkpoint_or_of_another_format() {
        const KIND: CheckpointKind<u32> =
            CheckpointKind { learner: "Test", format: 2, may_change: "nothing", adopt: |_, _| {} };
        let out = scratch("handshake");
        type Opened = (RunFolder<u32>, Start<serde_json::Value, serde_json::Value>);
        let open = |resume, format| -> Result<Opened, OpenError> {
            RunFolder::open(&out, resume, CheckpointKind { format, ..KIND }, &7, &"description")
        };
        let err = open(true, 2).unwrap_err();
        assert!(err.to_string().contains("it holds no checkpoint"), "{err}");
        assert!(!out.join("config.json").exists(), "a refused start writes nothing");
        let (folder, start) = open(false, 2).unwrap();
        assert!(matches!(start, Start::Fresh));
        let back: String = read_json(&out.join("config.json")).unwrap();
        assert_eq!(back, "description");
        let tensors = [NamedTensor { name: "w".into(), shape: vec![1], data: vec![0.5] }];
        let dir = folder.save(3, &tensors, &serde_json::json!({"a": 1}), &serde_json::json!({"b": 2})).unwrap();
        let (_, metadata) = load_tensors(&dir.join("tensors.safetensors")).unwrap();
        assert_eq!(metadata["format"], "bicql Test checkpoint v2");
        drop(folder);
        let err = open(true, 3).unwrap_err();
        assert!(err.to_string().contains("checkpoint format 2 (this bicql reads 3)"), "{err}");
        let (_, start) = open(true, 2).unwrap();
        let Start::Resume(saved) = start else { panic!("the checkpoint was saved") };
        assert_eq!((saved.dir, saved.tensors), (dir, tensors.to_vec()));
        // Both parts are read from the one flat object.
        assert_eq!(saved.learner["a"], 1);
        assert_eq!(saved.state["b"], 2);
        std::fs::remove_dir_all(&out).unwrap();
    }

    #[test]
    fn a_released_lock_is_free_again_while_other_threads_start_processes() {
        // A child being started holds a copy of every open file until its exec; the lock this
        // process just released must not read as busy for that moment (CI saw it once).
        let dir = scratch("lock-and-spawn");
        let stop = std::sync::Arc::new(std::sync::atomic::AtomicBool::new(false));
        let spawner = {
            let stop = stop.clone();
            std::thread::spawn(move || {
                while !stop.load(std::sync::atomic::Ordering::Relaxed) {
                    let _ = std::process::Command::new("true").status();
                }
            })
        };
        for _ in 0..300 {
            let held = OutputLock::acquire(&dir).unwrap();
            drop(held);
        }
        let held = OutputLock::acquire(&dir).unwrap();
        let busy = OutputLock::acquire(&dir).unwrap_err();
        assert!(matches!(busy, StoreError::Busy { .. }), "{busy}");
        drop(held);
        stop.store(true, std::sync::atomic::Ordering::Relaxed);
        spawner.join().unwrap();
        std::fs::remove_dir_all(&dir).unwrap();
    }

    #[test]
    fn bad_files_name_themselves() {
        let dir = scratch("bad");
        let path = dir.join("broken.safetensors");
        write_atomic(&path, b"definitely not safetensors").unwrap();
        let err = load_tensors(&path).unwrap_err();
        assert!(err.to_string().contains("broken.safetensors"), "{err}");
        let err = read_json::<Vec<i32>>(&path).unwrap_err();
        assert!(err.to_string().contains("broken.safetensors"), "{err}");
        let err = load_tensors(&dir.join("missing.safetensors")).unwrap_err();
        let nan = dir.join("nan.safetensors");
        let t = NamedTensor { name: "w".into(), shape: vec![3], data: vec![1.0, f32::NAN, 2.0] };
        save_tensors(&nan, &[t], &BTreeMap::new()).unwrap();
        assert!(load_tensors(&nan).is_ok());
        let refused = load_finite_tensors(&nan).unwrap_err().to_string();
        assert!(refused.contains("nan.safetensors") && refused.contains("tensor w holds NaN at index 1"), "{refused}");
        assert!(matches!(err, StoreError::Io { action: "read", .. }), "{err}");
        let wrong = NamedTensor { name: "x".into(), shape: vec![3], data: vec![1.0] };
        assert!(save_tensors(&path, &[wrong], &BTreeMap::new()).is_err());
        std::fs::remove_dir_all(&dir).unwrap();
    }
}
