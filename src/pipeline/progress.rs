//! Progress of a run: indicatif bars on a terminal, plain timestamped lines otherwise, nothing
//! but errors with `--quiet`. A stage reports through the [`Progress`] handle it is given and
//! never learns which of these it is talking to.

use std::io::IsTerminal;
use std::sync::Mutex;
use std::sync::atomic::{AtomicU64, Ordering};
use std::time::{Duration, Instant};

use indicatif::{MultiProgress, ProgressBar, ProgressDrawTarget, ProgressStyle};

#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Mode {
    Bars,
    Lines,
    Quiet,
}

impl Mode {
    /// Bars when stderr (where events and progress go; results go to stdout) is a terminal,
    /// plain lines otherwise.
    pub fn detect(quiet: bool) -> Mode {
        if quiet {
            Mode::Quiet
        } else if std::io::stderr().is_terminal() {
            Mode::Bars
        } else {
            Mode::Lines
        }
    }
}

/// Run-level reporter: hands out per-stage progress handles and prints run events.
#[derive(Clone)]
pub struct Reporter {
    mode: Mode,
    multi: MultiProgress,
    started: Instant,
}

impl Reporter {
    pub fn new(mode: Mode) -> Self {
        let multi = MultiProgress::with_draw_target(match mode {
            Mode::Bars => ProgressDrawTarget::stderr(),
            _ => ProgressDrawTarget::hidden(),
        });
        Reporter {
            mode,
            multi,
            started: Instant::now(),
        }
    }

    /// A run event ("cached", "done", ...). Printed above the bars, or as a line.
    pub fn event(&self, message: &str) {
        match self.mode {
            Mode::Quiet => {}
            Mode::Bars => {
                let _ = self.multi.println(message);
            }
            Mode::Lines => eprintln!("[{:>7.1}s] {message}", self.started.elapsed().as_secs_f64()),
        }
    }

    /// A warning is shown even with `--quiet`.
    pub fn warn(&self, message: &str) {
        if self.mode == Mode::Bars {
            self.multi.suspend(|| eprintln!("warning: {message}"));
        } else {
            eprintln!("warning: {message}");
        }
    }

    pub fn stage(&self, name: &str) -> Progress {
        let bar = (self.mode == Mode::Bars).then(|| {
            let bar = self.multi.add(ProgressBar::new(0));
            bar.set_style(
                ProgressStyle::with_template(
                    "{prefix:>16.bold} [{elapsed_precise}] {wide_bar} {pos}/{len} eta {eta} {msg}",
                )
                .unwrap_or_else(|_| ProgressStyle::default_bar()),
            );
            bar.set_prefix(name.to_owned());
            bar.enable_steady_tick(Duration::from_millis(250));
            bar
        });
        Progress {
            name: name.to_owned(),
            mode: self.mode,
            bar,
            total: AtomicU64::new(0),
            pos: AtomicU64::new(0),
            last_line: Mutex::new(None),
            started: Instant::now(),
        }
    }
}

/// A stage's progress handle.
pub struct Progress {
    name: String,
    mode: Mode,
    bar: Option<ProgressBar>,
    total: AtomicU64,
    pos: AtomicU64,
    last_line: Mutex<Option<(Instant, u64)>>,
    started: Instant,
}

impl Progress {
    pub fn set_total(&self, total: u64) {
        self.total.store(total, Ordering::Relaxed);
        if let Some(bar) = &self.bar {
            bar.set_length(total);
        }
    }

    pub fn set_position(&self, pos: u64) {
        self.pos.store(pos, Ordering::Relaxed);
        if let Some(bar) = &self.bar {
            bar.set_position(pos);
        }
        self.maybe_line();
    }

    pub fn inc(&self, delta: u64) {
        let pos = self.pos.fetch_add(delta, Ordering::Relaxed) + delta;
        if let Some(bar) = &self.bar {
            bar.set_position(pos);
        }
        self.maybe_line();
    }

    pub fn set_message(&self, message: impl Into<String>) {
        if let Some(bar) = &self.bar {
            bar.set_message(message.into());
        }
    }

    /// In line mode, at most one line per 5 s or per quarter of the work.
    fn maybe_line(&self) {
        if self.mode != Mode::Lines {
            return;
        }
        let total = self.total.load(Ordering::Relaxed);
        let pos = self.pos.load(Ordering::Relaxed);
        let Ok(mut last) = self.last_line.lock() else {
            return;
        };
        let now = Instant::now();
        let due = match *last {
            None => true,
            Some((at, at_pos)) => {
                now.duration_since(at) >= Duration::from_secs(5)
                    || (total > 0 && (pos - at_pos.min(pos)) * 4 >= total)
                    || (total > 0 && pos == total)
            }
        };
        if !due {
            return;
        }
        *last = Some((now, pos));
        let elapsed = self.started.elapsed().as_secs_f64();
        if total > 0 {
            let eta = elapsed * (total.saturating_sub(pos)) as f64 / pos.max(1) as f64;
            eprintln!(
                "  {}: {pos}/{total} ({:.0}%) elapsed {elapsed:.1}s eta {eta:.1}s",
                self.name,
                100.0 * pos as f64 / total as f64
            );
        } else {
            eprintln!("  {}: {pos} elapsed {elapsed:.1}s", self.name);
        }
    }

    pub(crate) fn finish(&self) {
        if let Some(bar) = &self.bar {
            bar.finish_and_clear();
        }
    }
}
