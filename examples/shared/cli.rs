//! The command-line conventions every example follows, in one place.
//!
//! - **One error style.** A run that fails prints exactly one line `error: …` on stderr and
//!   exits with status 2 for bad input or a refused resource (an invalid flag, a malformed
//!   file, a memory cap, an unwritable `--out`, a full disk) and 1 for an internal failure (a
//!   solver that did not converge, a singular system, a diverging learner). [`main_with`] maps a
//!   [`Failure`] to that line and status; `From<coordinated_rl::Error>` classifies library
//!   errors.
//! - **Standard output that may go away.** [`Stdout`] (from [`stdout`]) is written with
//!   `writeln!(out, …)` and never panics: a closed pipe (`… | head -1`) ends the program
//!   quietly with status 0, any other write error (`> /dev/full`) with one `error:` line and
//!   status 2.
//! - **Bounded resources.** [`parse_memory_cap`] parses `--memory-cap` (`4G`, `512M`, …) and
//!   [`thread_count`] bounds `--threads` (at most [`MAX_THREADS`], and their stacks within the
//!   memory cap).
//! - **Result files as one set.** [`prepare_out_dir`] creates and checks `--out` before any
//!   computation; a [`ResultSet`] writes a run's files to temporary names, renames them into
//!   place and writes a manifest `<name>.manifest.json` *last*, listing every file with its
//!   size and FNV-1a hash. The previous manifest is removed before the first rename, so a
//!   reader who finds a manifest whose files match it has one complete run; a run killed
//!   between the renames leaves no manifest. Temporary files are removed on every error path
//!   (and stale ones of killed runs by the next run).
//!
//! Include it with `#[path = "shared/cli.rs"] mod cli;` (the figure examples reach it through
//! `figure::cli`).

#![allow(dead_code)]

use std::fmt;
use std::io::{self, Write};
use std::path::{Path, PathBuf};
use std::process::ExitCode;

use coordinated_rl::Error;
use coordinated_rl::memory::{MemoryCap, MemoryEstimate};

/// Most worker threads an example starts (`--threads`).
pub const MAX_THREADS: usize = 1024;

/// Stack reserved per worker thread in the thread-count check (rayon's default, 2 MiB).
pub const THREAD_STACK_BYTES: u128 = 2 << 20;

/// Why a run ends early: the one line to print and the exit status.
#[derive(Debug)]
pub struct Failure {
    code: u8,
    message: String,
}

impl Failure {
    /// Bad input or a refused resource: exit status 2.
    pub fn input(message: impl fmt::Display) -> Self {
        Failure {
            code: 2,
            message: message.to_string(),
        }
    }

    /// An internal failure: exit status 1.
    pub fn internal(message: impl fmt::Display) -> Self {
        Failure {
            code: 1,
            message: message.to_string(),
        }
    }

    /// The exit status (1 or 2).
    pub fn code(&self) -> u8 {
        self.code
    }

    /// The message, without the `error: ` prefix.
    pub fn message(&self) -> &str {
        &self.message
    }
}

impl fmt::Display for Failure {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(&self.message)
    }
}

impl From<Error> for Failure {
    /// Errors of the computation itself (a solve that failed, a learner that diverged) are
    /// internal; everything else a user can cause with flags or files.
    fn from(e: Error) -> Self {
        match e {
            Error::Singular { .. }
            | Error::Diverged { .. }
            | Error::NotConverged { .. }
            | Error::LpFailed { .. }
            | Error::WorkspaceMismatch
            | Error::Serialization { .. } => Failure::internal(e),
            _ => Failure::input(e),
        }
    }
}

/// One line on stderr (never panics, even when stderr is closed).
fn report(message: &str) {
    // Keep the promise of one line even when a message carries a newline.
    let line = message.replace('\n', " ");
    let _ = writeln!(io::stderr().lock(), "error: {line}");
}

/// Runs `run`, prints a failure as one `error: …` line and returns its exit status; flushes
/// standard output at the end (a closed pipe then ends quietly).
pub fn main_with(run: impl FnOnce() -> Result<(), Failure>) -> ExitCode {
    match run() {
        Ok(()) => {
            if let Err(e) = io::stdout().lock().flush() {
                stdout_failed(e);
            }
            ExitCode::SUCCESS
        }
        Err(f) => {
            report(&f.message);
            ExitCode::from(f.code)
        }
    }
}

/// Parses the command line: an invalid flag gives one `error: …` line (clap's first) and exit
/// status 2; `--help` and `--version` print in full and exit 0.
pub fn parse_args<A: clap::Parser>() -> A {
    match A::try_parse() {
        Ok(a) => a,
        Err(e) if !e.use_stderr() => {
            let mut out = stdout();
            let text = e.to_string();
            if text.ends_with('\n') {
                write!(out, "{text}");
            } else {
                writeln!(out, "{text}");
            }
            out.flush();
            std::process::exit(0)
        }
        Err(e) => {
            let text = e.to_string();
            let first = text
                .lines()
                .find(|l| !l.trim().is_empty())
                .unwrap_or("invalid arguments");
            report(first.trim_start_matches("error: "));
            std::process::exit(2)
        }
    }
}

/// Standard output whose `writeln!` never panics (see the module docs).
pub struct Stdout(io::Stdout);

/// The checked standard output.
pub fn stdout() -> Stdout {
    Stdout(io::stdout())
}

impl Stdout {
    /// Writes `args`; on failure ends the program (quietly for a closed pipe).
    pub fn write_fmt(&mut self, args: fmt::Arguments<'_>) {
        if let Err(e) = self.0.lock().write_fmt(args) {
            stdout_failed(e);
        }
    }

    /// Flushes; on failure ends the program as [`Stdout::write_fmt`].
    pub fn flush(&mut self) {
        if let Err(e) = self.0.lock().flush() {
            stdout_failed(e);
        }
    }
}

/// Ends the program after a failed write to stdout: quietly (status 0) when the reader went
/// away, with one line and status 2 otherwise (e.g. a full device).
fn stdout_failed(e: io::Error) -> ! {
    if e.kind() == io::ErrorKind::BrokenPipe {
        std::process::exit(0)
    }
    report(&format!("cannot write to standard output: {e}"));
    std::process::exit(2)
}

/// clap value parser of `--memory-cap`: a size such as `4G`, `512M`, `100k` or a byte count.
pub fn parse_memory_cap(text: &str) -> Result<MemoryCap, String> {
    MemoryCap::parse(text).map_err(|e| e.to_string())
}

/// The worker-thread count for `--threads` (`None` or 0: all cores), refused above
/// [`MAX_THREADS`] or when the threads' stacks ([`THREAD_STACK_BYTES`] each) exceed `cap`.
pub fn thread_count(requested: Option<usize>, cap: MemoryCap) -> Result<usize, Failure> {
    let threads = match requested {
        None | Some(0) => std::thread::available_parallelism().map_or(1, |n| n.get()),
        Some(t) => t,
    };
    if threads > MAX_THREADS {
        return Err(Failure::input(format!(
            "--threads {threads} is above the cap of {MAX_THREADS} worker threads"
        )));
    }
    let mut need = MemoryEstimate::new(format!("stacks of {threads} worker threads"));
    need.add_bytes(THREAD_STACK_BYTES * threads as u128);
    cap.check(&need)?;
    Ok(threads)
}

/// A rayon pool of `threads` threads (an internal failure if the OS refuses them).
pub fn thread_pool(threads: usize) -> Result<rayon::ThreadPool, Failure> {
    rayon::ThreadPoolBuilder::new()
        .num_threads(threads)
        .build()
        .map_err(|e| Failure::input(format!("cannot start {threads} worker threads: {e}")))
}

/// Creates `path` (and its parents) if needed and checks that it is a writable directory, by
/// creating and removing a probe file; the message names the path.
pub fn prepare_out_dir(path: &Path) -> Result<PathBuf, Failure> {
    let bad = |what: &str, e: &dyn fmt::Display| {
        Failure::input(format!("--out {}: {what}: {e}", path.display()))
    };
    std::fs::create_dir_all(path).map_err(|e| bad("cannot create the directory", &e))?;
    if !path.is_dir() {
        return Err(Failure::input(format!(
            "--out {}: not a directory",
            path.display()
        )));
    }
    let probe = path.join(format!(".probe-{}", std::process::id()));
    std::fs::File::create(&probe)
        .and_then(|mut f| f.write_all(b"probe"))
        .map_err(|e| {
            let _ = std::fs::remove_file(&probe);
            bad("not writable", &e)
        })?;
    std::fs::remove_file(&probe).map_err(|e| bad("cannot remove a probe file", &e))?;
    Ok(path.to_path_buf())
}

/// FNV-1a, 64 bits: a cheap fingerprint of each file for the manifest.
fn fnv1a64(bytes: &[u8]) -> u64 {
    let mut h = 0xcbf2_9ce4_8422_2325u64;
    for &b in bytes {
        h ^= u64::from(b);
        h = h.wrapping_mul(0x0000_0100_0000_01b3);
    }
    h
}

/// The files of one run, written as one set (see the module docs).
pub struct ResultSet {
    dir: PathBuf,
    name: String,
    /// (temporary path, final file name, bytes, hash) of every file added.
    staged: Vec<(PathBuf, String, usize, u64)>,
}

impl ResultSet {
    /// A set named `name` in `dir` (a directory from [`prepare_out_dir`]). Removes temporary
    /// files that killed runs of the same name left behind.
    pub fn new(dir: &Path, name: &str) -> Self {
        if let Ok(entries) = std::fs::read_dir(dir) {
            let ours = format!(".{name}.");
            for entry in entries.flatten() {
                let file = entry.file_name();
                let file = file.to_string_lossy();
                // `.<name>.<file>.tmp-<pid>` (this helper) and `<name>.<ext>.tmp` (older
                // versions of the figure examples).
                let stale = (file.starts_with(&ours) && file.contains(".tmp-"))
                    || (file.starts_with(&format!("{name}.")) && file.ends_with(".tmp"));
                if stale {
                    let _ = std::fs::remove_file(entry.path());
                }
            }
        }
        ResultSet {
            dir: dir.to_path_buf(),
            name: name.to_string(),
            staged: Vec::new(),
        }
    }

    /// The manifest's file name, `<name>.manifest.json`.
    pub fn manifest_name(&self) -> String {
        format!("{}.manifest.json", self.name)
    }

    /// Writes `contents` to a temporary file (synced) that [`ResultSet::commit`] renames to
    /// `file_name`.
    pub fn add(&mut self, file_name: &str, contents: &[u8]) -> Result<(), Failure> {
        let tmp = self.dir.join(format!(
            ".{}.{file_name}.tmp-{}",
            self.name,
            std::process::id()
        ));
        // Registered first, so that Drop removes a partly written file too.
        self.staged.push((
            tmp.clone(),
            file_name.to_string(),
            contents.len(),
            fnv1a64(contents),
        ));
        write_synced(&tmp, contents)
            .map_err(|e| Failure::input(format!("cannot write {}: {e}", tmp.display())))
    }

    /// Removes the previous manifest, renames every file into place and writes the new
    /// manifest last.
    pub fn commit(mut self) -> Result<(), Failure> {
        let manifest = self.dir.join(self.manifest_name());
        match std::fs::remove_file(&manifest) {
            Ok(()) => {}
            Err(e) if e.kind() == io::ErrorKind::NotFound => {}
            Err(e) => {
                return Err(Failure::input(format!(
                    "cannot replace {}: {e}",
                    manifest.display()
                )));
            }
        }
        let mut files = Vec::new();
        for (tmp, file_name, bytes, hash) in std::mem::take(&mut self.staged) {
            let dest = self.dir.join(&file_name);
            if let Err(e) = std::fs::rename(&tmp, &dest) {
                let _ = std::fs::remove_file(&tmp);
                return Err(Failure::input(format!(
                    "cannot move {} into place: {e}",
                    dest.display()
                )));
            }
            files.push(serde_json::json!({
                "name": file_name,
                "bytes": bytes,
                "fnv1a64": format!("{hash:016x}"),
            }));
        }
        let text = serde_json::to_string_pretty(&serde_json::json!({
            "set": self.name,
            "complete": true,
            "files": files,
        }))
        .map_err(|e| Failure::internal(format!("manifest: {e}")))?;
        let tmp = self.dir.join(format!(
            ".{}.manifest.tmp-{}",
            self.name,
            std::process::id()
        ));
        let written =
            write_synced(&tmp, text.as_bytes()).and_then(|()| std::fs::rename(&tmp, &manifest));
        if let Err(e) = written {
            let _ = std::fs::remove_file(&tmp);
            return Err(Failure::input(format!(
                "cannot write {}: {e}",
                manifest.display()
            )));
        }
        // Make the renames durable (best effort: not every platform syncs directories).
        if let Ok(d) = std::fs::File::open(&self.dir) {
            let _ = d.sync_all();
        }
        Ok(())
    }
}

impl Drop for ResultSet {
    /// Removes the temporary files of a set that was not committed.
    fn drop(&mut self) {
        for (tmp, ..) in &self.staged {
            let _ = std::fs::remove_file(tmp);
        }
    }
}

/// Writes and syncs a file.
fn write_synced(path: &Path, contents: &[u8]) -> io::Result<()> {
    let mut f = std::fs::File::create(path)?;
    f.write_all(contents)?;
    f.sync_all()
}
