//! Child processes that end with flywheel: a leaf anyone may use.

use std::process::Command;

/// The child gets SIGKILL when flywheel dies (the thread that started it, precisely: start it
/// from a thread that outlives it). What the child starts in turn is not covered: those are
/// found by `store::WRITER_ENV` and ended by the next holder of the artifact's lock.
#[cfg(target_os = "linux")]
pub fn kill_with_parent(cmd: &mut Command) {
    use std::os::unix::process::CommandExt;
    // SAFETY: prctl is async-signal-safe and touches no memory of the parent.
    unsafe {
        cmd.pre_exec(|| {
            libc::prctl(libc::PR_SET_PDEATHSIG, libc::SIGKILL);
            Ok(())
        });
    }
}

#[cfg(not(target_os = "linux"))]
pub fn kill_with_parent(_: &mut Command) {}
