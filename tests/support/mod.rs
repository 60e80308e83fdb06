//! What the integration tests (and benches) share: the committed artifacts of a store as
//! their manifests list them, a median, and the Python that runs the independent readers and writers
//! of `tests/python/requirements.txt` (pyarrow, mcap, the `rerun` CLI, ...), set up by the
//! tests themselves so that `cargo test --release` works on a fresh clone.
//!
//! `FLYWHEEL_TEST_VENV=DIR` names a virtual environment (or any prefix with `bin/python3`) that
//! already has them. Otherwise the first test that needs Python creates one under the target
//! directory (`CARGO_TARGET_TMPDIR/python-venv`) with `python3 -m venv` and `pip install -r
//! tests/python/requirements.txt`, says so once on stderr, and reuses it until the
//! requirements file changes. What it cannot do (no `python3`, no `venv` module, no network
//! to PyPI) fails every such test with one line naming what to install.

#![allow(dead_code)]

use std::ffi::OsString;
use std::path::{Path, PathBuf};
use std::process::Command;
use std::sync::OnceLock;

const REQUIREMENTS: &str = concat!(env!("CARGO_MANIFEST_DIR"), "/tests/python/requirements.txt");

/// The environment's root: `bin/python3`, `bin/rerun`.
pub fn venv() -> &'static Path {
    static VENV: OnceLock<Result<PathBuf, String>> = OnceLock::new();
    match VENV.get_or_init(set_up) {
        Ok(dir) => dir,
        Err(why) => panic!("{why}"),
    }
}

/// The Python with the test requirements.
pub fn python() -> Command {
    Command::new(venv().join("bin/python3"))
}

/// What the test venv's Python prints as JSON running `code` on `file` (`sys.argv[1]`):
/// an independent reader's view of one of our files. Fails with its stderr.
pub fn python_json(code: &str, file: &Path) -> serde_json::Value {
    let out = python()
        .args(["-c", code])
        .arg(file)
        .output()
        .expect("the test venv's python3 runs");
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    serde_json::from_slice(&out.stdout).expect("one JSON value on stdout")
}

/// The Python that runs Gymnasium environments in the bridge's tests (`FLYWHEEL_PYTHON`):
/// the test venv's, with Mesa's EGL there for MuJoCo's frames.
pub fn gym_python() -> PathBuf {
    require_egl();
    venv().join("bin/python3")
}

/// A program the requirements install (e.g. `rerun`).
pub fn program(name: &str) -> Command {
    Command::new(venv().join("bin").join(name))
}

/// `PATH` with the environment's `bin/` first, for programs that start its tools themselves
/// (`flywheel view` starts `rerun`).
pub fn path_with_venv() -> OsString {
    let mut dirs = vec![venv().join("bin")];
    if let Some(path) = std::env::var_os("PATH") {
        dirs.extend(std::env::split_paths(&path));
    }
    std::env::join_paths(dirs).unwrap_or_default()
}

/// A Vulkan driver for the headless viewer: Mesa's software one (Debian's
/// `mesa-vulkan-drivers`) is installed when none is found, as the Slurm tests install Slurm.
pub fn require_vulkan() {
    fn found() -> bool {
        std::env::var_os("VK_ICD_FILENAMES").is_some()
            || has_json(&["/usr/share/vulkan/icd.d", "/etc/vulkan/icd.d"])
    }
    if !found() {
        install_debian(
            &["mesa-vulkan-drivers"],
            "the headless viewer renders through a Vulkan driver",
        );
        assert!(
            found(),
            "mesa-vulkan-drivers is installed but no Vulkan driver is listed"
        );
    }
}

/// Mesa's EGL, through which MuJoCo draws headless frames (the Gymnasium bridge's tests):
/// Debian's `libegl1`, `libegl-mesa0` and `libgl1-mesa-dri`, installed when no EGL vendor is
/// found.
pub fn require_egl() {
    fn found() -> bool {
        has_json(&["/usr/share/glvnd/egl_vendor.d", "/etc/glvnd/egl_vendor.d"])
    }
    if !found() {
        install_debian(
            &["libegl1", "libegl-mesa0", "libgl1-mesa-dri"],
            "MuJoCo draws headless frames through Mesa's EGL",
        );
        assert!(
            found(),
            "Mesa's EGL is installed but no EGL vendor is listed"
        );
    }
}

fn has_json(dirs: &[&str]) -> bool {
    dirs.iter()
        .filter_map(|d| std::fs::read_dir(d).ok())
        .flatten()
        .any(|e| e.is_ok_and(|e| e.path().extension().is_some_and(|x| x == "json")))
}

/// Installs Debian packages with `apt-get` (as root, or through `sudo -n`), one test binary at
/// a time; fails with one line naming the command to run where it cannot.
fn install_debian(packages: &[&str], why: &str) {
    let by_hand = format!("{why} (Debian: apt install {})", packages.join(" "));
    let dir = Path::new(env!("CARGO_TARGET_TMPDIR"));
    std::fs::create_dir_all(dir).unwrap_or_else(|e| panic!("cannot create {}: {e}", dir.display()));
    let lock = std::fs::File::create(dir.join("apt.lock"))
        .and_then(|f| f.lock().map(|()| f))
        .unwrap_or_else(|e| panic!("cannot lock {}/apt.lock: {e}", dir.display()));
    let installed = || {
        Command::new("dpkg")
            .arg("-s")
            .args(packages)
            .output()
            .is_ok_and(|o| o.status.success())
    };
    if installed() {
        return;
    }
    let root = unsafe { libc::geteuid() } == 0;
    let sudo = !root
        && Command::new("sudo")
            .args(["-n", "true"])
            .output()
            .is_ok_and(|o| o.status.success());
    assert!(root || sudo, "{by_hand}: not root and no passwordless sudo");
    eprintln!(
        "tests: {why}; installing {} with apt-get (once)",
        packages.join(" ")
    );
    let apt = |args: &[&str]| {
        let mut cmd = Command::new(if root { "apt-get" } else { "sudo" });
        if !root {
            cmd.args(["-n", "apt-get"]);
        }
        cmd.args(args)
            .env("DEBIAN_FRONTEND", "noninteractive")
            .output()
            .map_err(|e| e.to_string())
            .and_then(|o| {
                if o.status.success() {
                    Ok(())
                } else {
                    Err(last_line(&o.stderr))
                }
            })
    };
    let mut install = vec!["install", "-y", "-qq"];
    install.extend(packages);
    if apt(&install).is_err()
        && let Err(e) = apt(&["update", "-qq"]).and_then(|()| apt(&install))
    {
        panic!("{by_hand}: apt-get failed: {e}");
    }
    drop(lock);
}

/// The `rerun` executable itself, not the Python wrapper `bin/rerun` that starts it as a
/// child: a signal sent to the wrapper does not reach the viewer.
pub fn rerun_executable() -> PathBuf {
    let out = python()
        .args([
            "-c",
            "import os, rerun_cli; print(os.path.join(os.path.dirname(rerun_cli.__file__), 'rerun'))",
        ])
        .output()
        .expect("the test venv's python3 runs");
    assert!(out.status.success(), "{}", last_line(&out.stderr));
    PathBuf::from(String::from_utf8_lossy(&out.stdout).trim())
}

fn set_up() -> Result<PathBuf, String> {
    if let Some(dir) = std::env::var_os("FLYWHEEL_TEST_VENV") {
        let dir = PathBuf::from(dir);
        return if dir.join("bin/python3").exists() {
            Ok(dir)
        } else {
            Err(format!(
                "FLYWHEEL_TEST_VENV={} has no bin/python3",
                dir.display()
            ))
        };
    }
    let wanted = std::fs::read_to_string(REQUIREMENTS)
        .map_err(|e| format!("cannot read {REQUIREMENTS}: {e}"))?;
    let dir = Path::new(env!("CARGO_TARGET_TMPDIR")).join("python-venv");
    let stamp = dir.join("requirements.txt");
    std::fs::create_dir_all(env!("CARGO_TARGET_TMPDIR"))
        .map_err(|e| format!("cannot create {}: {e}", env!("CARGO_TARGET_TMPDIR")))?;
    // One test binary at a time sets it up; the others wait here and then find it ready.
    let lock = std::fs::File::create(dir.with_extension("lock"))
        .and_then(|f| f.lock().map(|()| f))
        .map_err(|e| format!("cannot lock {}: {e}", dir.display()))?;
    if std::fs::read_to_string(&stamp).is_ok_and(|have| have == wanted) {
        return Ok(dir);
    }
    eprintln!(
        "tests: setting up a Python environment at {} from tests/python/requirements.txt \
         (once, about a minute; FLYWHEEL_TEST_VENV=DIR uses one you have)",
        dir.display()
    );
    let _ = std::fs::remove_dir_all(&dir);
    let created = Command::new("python3")
        .args(["-m", "venv"])
        .arg(&dir)
        .output();
    match created {
        Err(e) => {
            return Err(format!(
                "the tests need python3 (3.10 or later) on PATH: {e} (Debian: apt install python3 python3-venv)"
            ));
        }
        Ok(out) if !out.status.success() => {
            return Err(format!(
                "python3 -m venv failed; install Python's venv module (Debian: apt install \
                 python3-venv): {}",
                last_line(&out.stderr)
            ));
        }
        Ok(_) => {}
    }
    let installed = Command::new(dir.join("bin/python3"))
        .args([
            "-m",
            "pip",
            "install",
            "--quiet",
            "--disable-pip-version-check",
            "-r",
        ])
        .arg(REQUIREMENTS)
        .output()
        .map_err(|e| format!("cannot run the new environment's python3: {e}"))?;
    if !installed.status.success() {
        return Err(format!(
            "pip install -r tests/python/requirements.txt into {} failed (it needs PyPI): {}",
            dir.display(),
            last_line(&installed.stderr)
        ));
    }
    // Written last: an interrupted install is redone next time.
    std::fs::write(&stamp, wanted).map_err(|e| format!("cannot write {}: {e}", stamp.display()))?;
    drop(lock);
    Ok(dir)
}

fn last_line(bytes: &[u8]) -> String {
    let text = String::from_utf8_lossy(bytes);
    text.lines()
        .rev()
        .find(|l| !l.trim().is_empty())
        .unwrap_or("")
        .trim()
        .to_owned()
}

/// One committed artifact: stage name, fingerprint, (output, digest) pairs.
pub type Artifact = (String, String, Vec<(String, String)>);

/// Every committed artifact of a store, from the manifests, sorted.
pub fn committed(store: &Path) -> Vec<Artifact> {
    let mut all = Vec::new();
    for stage in std::fs::read_dir(store).unwrap().flatten() {
        let name = stage.file_name().to_string_lossy().into_owned();
        if name.starts_with('.') || name == "runs" {
            continue;
        }
        for artifact in std::fs::read_dir(stage.path()).unwrap().flatten() {
            let Ok(bytes) = std::fs::read(artifact.path().join("manifest.json")) else {
                continue;
            };
            let m: serde_json::Value = serde_json::from_slice(&bytes).unwrap();
            let mut outputs: Vec<(String, String)> = m["outputs"]
                .as_object()
                .unwrap()
                .iter()
                .map(|(k, v)| (k.clone(), v["digest"].as_str().unwrap().to_owned()))
                .collect();
            outputs.sort();
            all.push((
                name.clone(),
                m["fingerprint"].as_str().unwrap().to_owned(),
                outputs,
            ));
        }
    }
    all.sort();
    all
}

/// Seconds `cmd` took to run to success; panics with its stderr if it failed.
pub fn seconds_to_succeed(cmd: &mut Command) -> f64 {
    let start = std::time::Instant::now();
    let out = cmd.output().expect("the command runs");
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    start.elapsed().as_secs_f64()
}

/// The middle value (the upper one of an even count).
pub fn median(mut v: Vec<f64>) -> f64 {
    v.sort_by(f64::total_cmp);
    v[v.len() / 2]
}
