//! Video features (LeRobot's mp4 files), decoded by an installed ffmpeg rather than a codec of
//! our own: `$FLYWHEEL_FFMPEG`, else `ffmpeg` on `PATH`.

use std::path::{Path, PathBuf};
use std::process::Command;

use super::frames::Rgb;
use super::trajectory::DataError;

/// What to tell a user without ffmpeg.
pub const MISSING: &str = "decoding video needs ffmpeg, which is not installed (not on PATH, \
    FLYWHEEL_FFMPEG unset); install it (`apt install ffmpeg`, or `pip install imageio-ffmpeg` \
    and point FLYWHEEL_FFMPEG at its binary)";

/// The ffmpeg to run, if one is installed.
pub fn ffmpeg() -> Option<PathBuf> {
    if let Some(path) = std::env::var_os("FLYWHEEL_FFMPEG") {
        return Some(PathBuf::from(path));
    }
    let path = std::env::var_os("PATH")?;
    std::env::split_paths(&path)
        .map(|dir| dir.join("ffmpeg"))
        .find(|candidate| candidate.is_file())
}

/// `count` frames of `file` from `from_seconds` on, as RGB8 at `size` (`[height, width]`).
pub fn decode_frames(
    file: &Path,
    from_seconds: f64,
    count: usize,
    size: [u32; 2],
) -> Result<Vec<Rgb>, DataError> {
    let invalid = |message: String| DataError::Invalid {
        path: file.to_path_buf(),
        message,
    };
    let Some(ffmpeg) = ffmpeg() else {
        return Err(invalid(MISSING.into()));
    };
    if !file.is_file() {
        return Err(invalid("video file is missing".into()));
    }
    let [height, width] = size;
    if height == 0 || width == 0 {
        return Err(invalid(format!("frame size {height}x{width} is empty")));
    }
    let output = Command::new(&ffmpeg)
        .args([
            "-v",
            "error",
            "-nostdin",
            "-ss",
            &format!("{from_seconds:.6}"),
            "-i",
        ])
        .arg(file)
        .args(["-frames:v", &count.to_string(), "-vf"])
        .arg(format!("scale={width}:{height}"))
        .args(["-f", "rawvideo", "-pix_fmt", "rgb24", "pipe:1"])
        .output()
        .map_err(|e| invalid(format!("cannot run {}: {e}", ffmpeg.display())))?;
    if !output.status.success() {
        return Err(invalid(format!(
            "ffmpeg failed ({}): {}",
            output.status,
            String::from_utf8_lossy(&output.stderr).trim()
        )));
    }
    let frame_len = (width * height * 3) as usize;
    let got = output.stdout.len() / frame_len;
    if got < count {
        return Err(invalid(format!(
            "holds {got} frames from {from_seconds:.3} s on, the episode has {count}"
        )));
    }
    Ok(output
        .stdout
        .chunks_exact(frame_len)
        .take(count)
        .map(|pixels| Rgb {
            width,
            height,
            pixels: pixels.to_vec(),
        })
        .collect())
}
