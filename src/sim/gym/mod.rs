//! Gymnasium environments as ground truth: a Meta-World task, gym-pusht or a user's own, run in
//! Python worker processes that flywheel starts and owns.
//!
//! A [`GymTask`] says which environment (`gym.make`'s id and kwargs), how its frames are drawn
//! (camera, flip, MuJoCo's fast renderer), its scripted expert and how flywheel's step maps to
//! the environment's (`action_repeat`). [`GymEnv`] is one worker (`python3 -c BOOTSTRAP TASK`,
//! running `worker.py`) holding one environment per slot, so one process runs several episodes
//! side by side. It speaks the binary protocol described at the top of `worker.py` over its
//! stdin (a socket) and a duplicate of its stdout (frames, states, actions, rewards and flags
//! as raw little-endian bytes; JSON only for the one handshake). A worker gets SIGKILL when flywheel dies, carries
//! the stage's writer token so a killed run's leftovers are found, and is killed when its
//! `GymEnv` drops. [`probe`] starts one worker to read the environment's shapes and the
//! versions of the packages that define it (what stage fingerprints include), once per
//! process and task.
//!
//! The interpreter is `FLYWHEEL_PYTHON` (default `python3`); a reply that takes longer than
//! `FLYWHEEL_GYM_TIMEOUT_S` seconds (default 120) is a hung worker.

use std::collections::{BTreeMap, HashMap, VecDeque};
use std::io::{BufRead, BufReader, Read, Write};
use std::os::unix::net::UnixStream;
use std::process::{Child, ChildStdout, Command, Stdio};
use std::sync::{Arc, Mutex, OnceLock};
use std::time::Duration;

use schemars::JsonSchema;
use serde::{Deserialize, Serialize};

use super::Observation;

/// The worker's source, handed over in [`WORKER_ENV`] and run by [`BOOTSTRAP`] (so `ps` shows
/// a short command line and tracebacks name the file).
const WORKER: &str = include_str!("worker.py");
const WORKER_ENV: &str = "FLYWHEEL_GYM_WORKER";
const BOOTSTRAP: &str = "import os; exec(compile(os.environ.pop('FLYWHEEL_GYM_WORKER'), \
                         'flywheel/sim/gym/worker.py', 'exec'))";

/// Lines of the worker's stderr kept for an error message.
const STDERR_LINES: usize = 40;

/// A Gymnasium environment as a task.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize, JsonSchema)]
#[serde(deny_unknown_fields)]
pub struct GymTask {
    /// The id `gym.make` takes; `module:Id` imports `module` first (it registers the id), e.g.
    /// `metaworld:Meta-World/goal_observable` or `gym_pusht:gym_pusht/PushT-v0`.
    pub gym: String,
    /// Keyword arguments of `gym.make`, e.g. `{env_name: coffee-pull-v3, seed: 0}`.
    #[serde(default, skip_serializing_if = "BTreeMap::is_empty")]
    pub kwargs: BTreeMap<String, serde_json::Value>,
    /// The name episodes carry in the trajectory table's `task` column (default: the id, with
    /// `env_name` when the kwargs have one).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub name: Option<String>,
    /// The MuJoCo camera frames are drawn from: a camera of the model by name (Meta-World's
    /// `corner`, `topview`, ...) or a free camera aimed at the workspace,
    /// `{lookat: [x, y, z], distance: D, azimuth: DEG, elevation: DEG}` (default: the model's
    /// free camera). With `render: env` the environment chooses.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub camera: Option<Camera>,
    /// Flip frames: Meta-World's `corner` camera draws upside down (`vertical`).
    #[serde(default, skip_serializing_if = "is_default")]
    pub flip: Flip,
    /// How frames are drawn: `fast` (default) renders MuJoCo environments at the frame size
    /// with shadows, reflections, skybox and multisampling off (MuJoCo's defaults draw every
    /// frame into a 640x480 buffer with 4x multisampling); `env` calls the environment's own `render()` (it must be
    /// made with `render_mode: rgb_array` and draw frames of `image_size`).
    #[serde(default, skip_serializing_if = "is_default")]
    pub render: Render,
    /// The scripted expert, `module:Class`: an object made with no arguments whose
    /// `get_action(obs)` returns the action (Meta-World's `metaworld.policies`).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub expert: Option<String>,
    /// Environment steps per flywheel step (rewards summed; success if any step succeeds).
    #[serde(default = "one", skip_serializing_if = "is_one")]
    pub action_repeat: u32,
    /// A method of the unwrapped environment called with the episode's seed before each reset,
    /// for environments whose `reset(seed=...)` ignores its seed (Meta-World's `seed`).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub seed_method: Option<String>,
    /// Attributes set on the unwrapped environment once it is made (Meta-World:
    /// `{_freeze_rand_vec: false, seeded_rand_vec: true}` for a new start per seed).
    #[serde(default, skip_serializing_if = "BTreeMap::is_empty")]
    pub unwrapped_attrs: BTreeMap<String, serde_json::Value>,
    /// The key of a dict observation that holds the proprioceptive state (e.g. `agent_pos`).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub state_key: Option<String>,
    /// The `info` key that says the episode succeeded (default `success`; gym-pusht:
    /// `is_success`).
    #[serde(default = "success_key", skip_serializing_if = "is_success_key")]
    pub success_key: String,
    /// A recorded episode (`collect`, `fold`, `evaluate`) ends at its first success (default),
    /// or, `false`, runs on to the step limit, every frame after it flagged with the
    /// environment's success: World4RL's fixed-length episodes, which give a success
    /// classifier the successful state on many frames, not one. Success is any step's either
    /// way; the learners' episodes (`online_ppo`, `refine`'s oracle) end at success as
    /// imagined ones do.
    #[serde(default = "yes", skip_serializing_if = "is_true")]
    pub stop_on_success: bool,
}

fn yes() -> bool {
    true
}
fn is_true(b: &bool) -> bool {
    *b
}

fn is_default<T: Default + PartialEq>(v: &T) -> bool {
    *v == T::default()
}
fn one() -> u32 {
    1
}
fn is_one(n: &u32) -> bool {
    *n == 1
}
fn success_key() -> String {
    "success".into()
}
fn is_success_key(k: &String) -> bool {
    k == "success"
}

/// Where frames are drawn from (see [`GymTask::camera`]).
#[derive(Clone, Debug, PartialEq, Serialize, JsonSchema)]
#[serde(untagged)]
pub enum Camera {
    /// A camera the model defines.
    Named(String),
    /// MuJoCo's free camera, looking at `lookat` (metres, world frame) from `distance` metres,
    /// turned by `azimuth` and tilted by `elevation` degrees (negative looks down).
    Free(FreeCamera),
}

#[derive(Clone, Debug, PartialEq, Serialize, Deserialize, JsonSchema)]
#[serde(deny_unknown_fields)]
pub struct FreeCamera {
    pub lookat: [f64; 3],
    pub distance: f64,
    pub azimuth: f64,
    pub elevation: f64,
}

/// A name or a map, with the map's own errors (an unknown or missing key by name) where an
/// untagged enum would say only that nothing matched.
impl<'de> Deserialize<'de> for Camera {
    fn deserialize<D: serde::Deserializer<'de>>(deserializer: D) -> Result<Self, D::Error> {
        struct Visitor;
        impl<'de> serde::de::Visitor<'de> for Visitor {
            type Value = Camera;
            fn expecting(&self, f: &mut std::fmt::Formatter) -> std::fmt::Result {
                f.write_str("a camera's name or {lookat, distance, azimuth, elevation}")
            }
            fn visit_str<E: serde::de::Error>(self, name: &str) -> Result<Camera, E> {
                Ok(Camera::Named(name.to_owned()))
            }
            fn visit_map<A: serde::de::MapAccess<'de>>(self, map: A) -> Result<Camera, A::Error> {
                FreeCamera::deserialize(serde::de::value::MapAccessDeserializer::new(map))
                    .map(Camera::Free)
            }
        }
        deserializer.deserialize_any(Visitor)
    }
}

#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize, JsonSchema)]
#[serde(rename_all = "lowercase")]
pub enum Flip {
    #[default]
    None,
    Vertical,
    Horizontal,
    Both,
}

#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize, JsonSchema)]
#[serde(rename_all = "lowercase")]
pub enum Render {
    #[default]
    Fast,
    Env,
}

impl GymTask {
    /// The name in the trajectory table's `task` column.
    pub fn name(&self) -> String {
        if let Some(name) = &self.name {
            return name.clone();
        }
        let id = self.gym.rsplit(':').next().unwrap_or(&self.gym);
        match self.kwargs.get("env_name").and_then(|v| v.as_str()) {
            Some(env) => format!("{id}:{env}"),
            None => id.to_owned(),
        }
    }

    /// The versions of the Python packages that define the environment (and Python's), as a
    /// worker reports them: what the fingerprints of the stages that run it hold.
    pub fn environment(&self) -> Result<serde_json::Value, String> {
        let spec = probe(self, None).map_err(|e| e.to_string())?;
        Ok(serde_json::to_value(spec.versions).unwrap_or_default())
    }

    /// What the worker is told: the task and the frame size.
    fn worker_json(&self, image_size: u32) -> String {
        let mut value = serde_json::to_value(self).unwrap_or_default();
        if let serde_json::Value::Object(map) = &mut value {
            map.insert("image_size".into(), image_size.into());
            // Defaults left out of the serialized form, said explicitly to the worker.
            map.insert("action_repeat".into(), self.action_repeat.into());
            map.insert("success_key".into(), self.success_key.clone().into());
        }
        value.to_string()
    }
}

/// What the worker says of its environment when it starts.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct GymSpec {
    pub action_low: Vec<f32>,
    pub action_high: Vec<f32>,
    pub state_dim: usize,
    pub frame_shape: Vec<usize>,
    /// Flywheel steps per second (the environment's `render_fps` over `action_repeat`).
    pub fps: f32,
    /// The Python packages that define the environment, with their versions (and Python's).
    pub versions: BTreeMap<String, String>,
}

/// Why a Gymnasium environment failed; every message names the environment.
#[derive(Debug, thiserror::Error)]
#[error("Gymnasium environment `{env}`: {problem}")]
pub struct GymError {
    pub env: String,
    pub problem: Problem,
}

#[derive(Debug, thiserror::Error)]
pub enum Problem {
    #[error(
        "cannot start Python `{python}`: {source} (install Python 3 with the benchmark's packages, \
         e.g. `pip install -r python/requirements/metaworld.txt`, or set FLYWHEEL_PYTHON)"
    )]
    NoPython {
        python: String,
        #[source]
        source: std::io::Error,
    },
    /// The Python exception's last line.
    #[error("{0}")]
    Python(String),
    #[error("the worker exited ({status}){}", last_line(.stderr))]
    Crashed { status: String, stderr: String },
    #[error("the worker did not answer within {0} s (hung?); it was killed")]
    Hung(u64),
    #[error("{0}")]
    Protocol(String),
    #[error("frames of {found:?}, not {wanted}x{wanted}x3 (image_size)")]
    FrameShape { found: Vec<usize>, wanted: u32 },
    /// A probe's error, said once already in full.
    #[error("{0}")]
    Probe(String),
    #[error("a state of {found} numbers, not {wanted} as at the first reset")]
    StateShape { found: usize, wanted: usize },
}

fn last_line(stderr: &str) -> String {
    match stderr.lines().rev().find(|l| !l.trim().is_empty()) {
        Some(line) => format!(": {}", line.trim()),
        None => String::new(),
    }
}

/// One observation from the worker.
#[derive(Clone, Debug)]
pub struct GymStep {
    pub observation: Observation,
    pub reward: f32,
    pub terminated: bool,
    pub truncated: bool,
    pub success: bool,
    /// The scripted expert's action in this state (empty without an expert).
    pub expert: Vec<f32>,
}

enum Reply {
    Handshake(Vec<u8>),
    Observation(Vec<u8>),
    Error(String),
}

/// One running worker and its environment.
pub struct GymEnv {
    label: String,
    child: Child,
    /// The worker's stdin: a socket, so a write to a worker that died fails with EPIPE
    /// instead of raising SIGPIPE (which the CLI leaves at its default, fatal action).
    stdin: UnixStream,
    /// The worker's replies, read in the caller's thread (a reader thread's hand-over cost a
    /// wake-up per step), after `poll` says they are there.
    stdout: BufReader<ChildStdout>,
    stderr: Arc<Mutex<VecDeque<String>>>,
    timeout: Duration,
    image_size: u32,
    spec: GymSpec,
}

fn python() -> String {
    std::env::var("FLYWHEEL_PYTHON").unwrap_or_else(|_| "python3".into())
}

fn timeout() -> Duration {
    let secs = std::env::var("FLYWHEEL_GYM_TIMEOUT_S")
        .ok()
        .and_then(|s| s.parse::<u64>().ok())
        .filter(|&s| s > 0)
        .unwrap_or(120);
    Duration::from_secs(secs)
}

impl GymEnv {
    /// Starts a worker for `task` drawing `image_size` frames and waits for its handshake.
    /// `mark` is an environment variable the worker carries (a stage's writer token, by which
    /// a killed run's leftover workers are found).
    pub fn start(
        task: &GymTask,
        image_size: u32,
        mark: Option<(&str, &str)>,
    ) -> Result<GymEnv, GymError> {
        GymEnv::launch(task, image_size, mark, true)
    }

    /// [`Self::start`], checking the frame's size against `image_size` only if `check`.
    fn launch(
        task: &GymTask,
        image_size: u32,
        mark: Option<(&str, &str)>,
        check: bool,
    ) -> Result<GymEnv, GymError> {
        let label = task.name();
        let err = |problem| GymError {
            env: label.clone(),
            problem,
        };
        let python = python();
        let mut cmd = Command::new(&python);
        let (ours, theirs) = UnixStream::pair().map_err(|e| {
            err(Problem::Protocol(format!(
                "cannot make the worker's socket: {e}"
            )))
        })?;
        cmd.arg("-c")
            .arg(BOOTSTRAP)
            .arg(task.worker_json(image_size))
            .env(WORKER_ENV, WORKER)
            .stdin(Stdio::from(std::os::fd::OwnedFd::from(theirs)))
            .stdout(Stdio::piped())
            .stderr(Stdio::piped())
            .env("PYTHONUNBUFFERED", "1");
        if std::env::var_os("MUJOCO_GL").is_none() {
            // Headless rendering on the CPU (Mesa's EGL) or a GPU.
            cmd.env("MUJOCO_GL", "egl");
        }
        if let Some((name, value)) = mark {
            cmd.env(name, value);
        }
        crate::child::kill_with_parent(&mut cmd);
        let mut child = cmd.spawn().map_err(|source| {
            err(Problem::NoPython {
                python: python.clone(),
                source,
            })
        })?;
        drop(cmd);
        let stdin = ours;
        let (Some(stdout), Some(stderr_pipe)) = (child.stdout.take(), child.stderr.take()) else {
            let _ = child.kill();
            return Err(err(Problem::Protocol(
                "the worker's pipes are missing".into(),
            )));
        };
        let stderr = Arc::new(Mutex::new(VecDeque::new()));
        let kept = Arc::clone(&stderr);
        std::thread::spawn(move || {
            for line in BufReader::new(stderr_pipe).lines().map_while(Result::ok) {
                if let Ok(mut kept) = kept.lock() {
                    if kept.len() == STDERR_LINES {
                        kept.pop_front();
                    }
                    kept.push_back(line);
                }
            }
        });
        let mut env = GymEnv {
            label,
            child,
            stdin,
            stdout: BufReader::with_capacity(1 << 16, stdout),
            stderr,
            timeout: timeout(),
            image_size,
            spec: GymSpec {
                action_low: vec![],
                action_high: vec![],
                state_dim: 0,
                frame_shape: vec![],
                fps: 0.0,
                versions: BTreeMap::new(),
            },
        };
        match env.reply()? {
            Reply::Handshake(json) => {
                env.spec = serde_json::from_slice(&json).map_err(|e| {
                    env.error(Problem::Protocol(format!(
                        "a handshake that is not the spec: {e}"
                    )))
                })?;
            }
            _ => return Err(env.error(Problem::Protocol("no handshake".into()))),
        }
        let wanted = [image_size as usize, image_size as usize, 3];
        if check && env.spec.frame_shape != wanted {
            return Err(env.error(Problem::FrameShape {
                found: env.spec.frame_shape.clone(),
                wanted: image_size,
            }));
        }
        Ok(env)
    }

    pub fn spec(&self) -> &GymSpec {
        &self.spec
    }

    /// Starts the episode of `seed` in slot 0.
    pub fn reset(&mut self, seed: u64) -> Result<GymStep, GymError> {
        self.send_reset(0, seed)?;
        self.receive()
    }

    /// One flywheel step (`action_repeat` environment steps) in slot 0.
    pub fn step(&mut self, action: &[f32]) -> Result<GymStep, GymError> {
        self.send_step(0, action)?;
        self.receive()
    }

    /// Asks slot `slot`'s environment (made on first use) to start the episode of `seed`; its
    /// observation is the next [`Self::receive`] after those already asked for.
    pub fn send_reset(&mut self, slot: u32, seed: u64) -> Result<(), GymError> {
        let mut payload = slot.to_le_bytes().to_vec();
        payload.extend_from_slice(&seed.to_le_bytes());
        self.request(b'R', &payload)
    }

    /// Asks slot `slot`'s environment for one step under `action`.
    pub fn send_step(&mut self, slot: u32, action: &[f32]) -> Result<(), GymError> {
        let mut payload = slot.to_le_bytes().to_vec();
        payload.extend(action.iter().flat_map(|a| a.to_le_bytes()));
        self.request(b'S', &payload)
    }

    /// The observation of the oldest request not yet received.
    pub fn receive(&mut self) -> Result<GymStep, GymError> {
        self.observation()
    }

    /// Ends the worker (it is of no use after an error) and says why.
    fn error(&mut self, problem: Problem) -> GymError {
        let _ = self.child.kill();
        let _ = self.child.wait();
        GymError {
            env: self.label.clone(),
            problem,
        }
    }

    fn request(&mut self, tag: u8, payload: &[u8]) -> Result<(), GymError> {
        let mut message = Vec::with_capacity(5 + payload.len());
        message.push(tag);
        message.extend_from_slice(&(payload.len() as u32).to_le_bytes());
        message.extend_from_slice(payload);
        if self.stdin.write_all(&message).is_err() || self.stdin.flush().is_err() {
            return Err(self.crashed());
        }
        Ok(())
    }

    /// The worker ended: its exit status and the last lines it wrote.
    fn crashed(&mut self) -> GymError {
        let mut status = String::from("its output closed; killed");
        for _ in 0..200 {
            if let Ok(Some(exit)) = self.child.try_wait() {
                status = exit.to_string();
                break;
            }
            std::thread::sleep(Duration::from_millis(10));
        }
        // The stderr reader may still be draining the last lines.
        std::thread::sleep(Duration::from_millis(50));
        let stderr = self
            .stderr
            .lock()
            .map(|l| l.iter().cloned().collect::<Vec<_>>().join("\n"))
            .unwrap_or_default();
        self.error(Problem::Crashed { status, stderr })
    }

    fn reply(&mut self) -> Result<Reply, GymError> {
        if self.stdout.buffer().is_empty() && !self.readable()? {
            let secs = self.timeout.as_secs();
            return Err(self.error(Problem::Hung(secs)));
        }
        match read_reply(&mut self.stdout) {
            Ok(Reply::Error(line)) => Err(self.error(Problem::Python(line))),
            Ok(reply) => Ok(reply),
            Err(_) => Err(self.crashed()),
        }
    }

    /// Whether the worker's stdout has bytes (or its end) within the timeout. A worker writes
    /// each reply whole, so once its first bytes are there the rest follow.
    fn readable(&mut self) -> Result<bool, GymError> {
        use std::os::fd::AsRawFd;
        let mut fds = libc::pollfd {
            fd: self.stdout.get_ref().as_raw_fd(),
            events: libc::POLLIN,
            revents: 0,
        };
        let ms = i32::try_from(self.timeout.as_millis()).unwrap_or(i32::MAX);
        loop {
            // SAFETY: one pollfd that lives across the call.
            let n = unsafe { libc::poll(&mut fds, 1, ms) };
            if n >= 0 {
                return Ok(n > 0);
            }
            let e = std::io::Error::last_os_error();
            if e.kind() != std::io::ErrorKind::Interrupted {
                return Err(self.error(Problem::Protocol(format!("poll: {e}"))));
            }
        }
    }

    fn observation(&mut self) -> Result<GymStep, GymError> {
        let bytes = match self.reply()? {
            Reply::Observation(bytes) => bytes,
            _ => return Err(self.error(Problem::Protocol("a second handshake".into()))),
        };
        let step = parse_observation(&bytes).map_err(|m| self.error(Problem::Protocol(m)))?;
        let size = self.image_size as usize;
        if step.1 != [size, size] {
            return Err(self.error(Problem::FrameShape {
                found: vec![step.1[0], step.1[1], 3],
                wanted: self.image_size,
            }));
        }
        if step.0.observation.state.len() != self.spec.state_dim {
            return Err(self.error(Problem::StateShape {
                found: step.0.observation.state.len(),
                wanted: self.spec.state_dim,
            }));
        }
        Ok(step.0)
    }
}

impl Drop for GymEnv {
    fn drop(&mut self) {
        if matches!(self.child.try_wait(), Ok(Some(_))) {
            return;
        }
        let _ = self.stdin.write_all(&[b'Q', 0, 0, 0, 0]);
        let _ = self.stdin.flush();
        for _ in 0..20 {
            if matches!(self.child.try_wait(), Ok(Some(_))) {
                return;
            }
            std::thread::sleep(Duration::from_millis(10));
        }
        let _ = self.child.kill();
        let _ = self.child.wait();
    }
}

fn read_reply(r: &mut impl Read) -> std::io::Result<Reply> {
    let mut head = [0u8; 5];
    r.read_exact(&mut head)?;
    let n = u32::from_le_bytes([head[1], head[2], head[3], head[4]]) as usize;
    let mut payload = vec![0u8; n];
    r.read_exact(&mut payload)?;
    Ok(match head[0] {
        b'H' => Reply::Handshake(payload),
        b'O' => Reply::Observation(payload),
        b'E' => Reply::Error(String::from_utf8_lossy(&payload).into_owned()),
        tag => {
            return Err(std::io::Error::new(
                std::io::ErrorKind::InvalidData,
                format!("unknown reply tag {tag}"),
            ));
        }
    })
}

/// An observation message: the step and the frame's height and width.
fn parse_observation(b: &[u8]) -> Result<(GymStep, [usize; 2]), String> {
    let mut at = 0usize;
    let mut take = |n: usize| -> Result<&[u8], String> {
        let part = b
            .get(at..at + n)
            .ok_or_else(|| format!("an observation cut short at byte {at} of {}", b.len()))?;
        at += n;
        Ok(part)
    };
    let u32_of = |s: &[u8]| u32::from_le_bytes([s[0], s[1], s[2], s[3]]) as usize;
    let floats = |s: &[u8]| -> Vec<f32> {
        s.chunks_exact(4)
            .map(|c| f32::from_le_bytes([c[0], c[1], c[2], c[3]]))
            .collect()
    };
    let flags = take(1)?[0];
    let reward = f32::from_le_bytes(take(4)?.try_into().map_err(|_| "reward")?);
    let n = u32_of(take(4)?);
    let state = floats(take(4 * n)?);
    let m = u32_of(take(4)?);
    let expert = floats(take(4 * m)?);
    let h = u32_of(take(4)?);
    let w = u32_of(take(4)?);
    let image = take(h * w * 3)?.to_vec();
    if at != b.len() {
        return Err(format!("{} bytes after the frame", b.len() - at));
    }
    Ok((
        GymStep {
            observation: Observation { image, state },
            reward,
            terminated: flags & 1 != 0,
            truncated: flags & 2 != 0,
            success: flags & 4 != 0,
            expert,
        },
        [h, w],
    ))
}

/// The environment's spec with frames of `image_size`, from a worker started for it once per
/// process and size; `None`: any size (for what does not depend on it: the versions, the
/// action and state sizes), so `flywheel plan` and every stage that names the task share one
/// worker. The error says why the environment cannot be made.
pub fn probe(task: &GymTask, image_size: Option<u32>) -> Result<GymSpec, GymError> {
    static SEEN: OnceLock<Mutex<HashMap<String, Result<GymSpec, String>>>> = OnceLock::new();
    let size = image_size.unwrap_or(32);
    let key = format!(
        "{}\0{}\0{}",
        python(),
        task.worker_json(size),
        image_size.is_some()
    );
    let seen = SEEN.get_or_init(Default::default);
    let known = seen.lock().ok().and_then(|s| s.get(&key).cloned());
    let found = match known {
        Some(found) => found,
        None => {
            let found = GymEnv::launch(task, size, None, image_size.is_some())
                .map(|env| env.spec().clone())
                .map_err(|e| e.problem.to_string());
            if let Ok(mut s) = seen.lock() {
                s.insert(key, found.clone());
            }
            found
        }
    };
    found.map_err(|problem| GymError {
        env: task.name(),
        problem: Problem::Probe(problem),
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn an_observation_message_parses_and_a_short_one_is_refused() {
        let mut b = vec![4u8 | 2];
        b.extend(1.5f32.to_le_bytes());
        b.extend(2u32.to_le_bytes());
        b.extend(0.25f32.to_le_bytes());
        b.extend((-1.0f32).to_le_bytes());
        b.extend(1u32.to_le_bytes());
        b.extend(0.5f32.to_le_bytes());
        b.extend(1u32.to_le_bytes());
        b.extend(2u32.to_le_bytes());
        b.extend([1, 2, 3, 4, 5, 6]);
        let (step, hw) = parse_observation(&b).unwrap();
        assert_eq!(hw, [1, 2]);
        assert!(step.success && step.truncated && !step.terminated);
        assert_eq!(step.reward, 1.5);
        assert_eq!(step.observation.state, vec![0.25, -1.0]);
        assert_eq!(step.expert, vec![0.5]);
        assert_eq!(step.observation.image, vec![1, 2, 3, 4, 5, 6]);
        assert!(parse_observation(&b[..b.len() - 1]).is_err());
    }

    #[test]
    fn a_camera_is_a_name_or_a_free_camera_whose_keys_are_checked() {
        let named: Camera = serde_json::from_str(r#""corner""#).unwrap();
        assert_eq!(named, Camera::Named("corner".into()));
        let free =
            r#"{"lookat": [0, 0.65, 0.15], "distance": 0.85, "azimuth": 150, "elevation": -35}"#;
        let Camera::Free(free) = serde_json::from_str(free).unwrap() else {
            panic!("not a free camera")
        };
        assert_eq!((free.lookat[1], free.elevation), (0.65, -35.0));
        // Serialized as written, so a named camera's fingerprint is what it was.
        assert_eq!(serde_json::to_string(&named).unwrap(), r#""corner""#);
        let err = serde_json::from_str::<Camera>(r#"{"lookat": [0, 0, 0], "distanse": 1}"#)
            .unwrap_err()
            .to_string();
        assert!(err.contains("unknown field `distanse`"), "{err}");
    }

    #[test]
    fn a_task_is_named_by_its_id_and_env_name() {
        let task: GymTask = serde_json::from_value(serde_json::json!({
            "gym": "metaworld:Meta-World/goal_observable",
            "kwargs": {"env_name": "coffee-pull-v3", "seed": 0}
        }))
        .unwrap();
        assert_eq!(task.name(), "Meta-World/goal_observable:coffee-pull-v3");
        let json: serde_json::Value = serde_json::from_str(&task.worker_json(64)).unwrap();
        assert_eq!(json["image_size"], 64);
        assert_eq!(json["action_repeat"], 1);
    }
}
