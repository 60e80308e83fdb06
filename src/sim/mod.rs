//! The built-in ground truth: a pixel manipulation simulator with a real 2-D physics engine
//! (rapier2d), anti-aliased rendering (tiny-skia), three tasks and scripted behaviour policies.
//!
//! An [`Env`] is deterministic per reset seed: the same seed and actions give the same frames,
//! states and rewards, on any thread. Episodes run in parallel with [`rollout::run_episodes`].

pub mod geometry;
pub mod gym;
pub mod physics;
pub mod policy;
pub mod push;
pub mod pusht;
pub mod reach;
pub mod render;
pub mod rollout;

use rand::SeedableRng;
use rand_pcg::Pcg64;
use schemars::JsonSchema;
use serde::{Deserialize, Serialize};

use render::Canvas;

/// The tasks.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, Serialize, Deserialize, JsonSchema)]
#[serde(rename_all = "lowercase")]
pub enum TaskKind {
    /// Move the pusher onto a target (sanity task).
    Reach,
    /// Push a block onto a goal region (the default flywheel task): its centre within 0.05
    /// of the goal's, 1.6 px at 32x32.
    Push,
    /// The same push, solved when the block's centre is on the goal disc (within 0.08, 2.6 px
    /// at 32x32): a success a pixel model at 32x32 can draw.
    #[serde(rename = "push_disc")]
    PushDisc,
    /// PushT as in Diffusion Policy and LeRobot.
    Pusht,
}

impl TaskKind {
    pub const ALL: [TaskKind; 4] = [
        TaskKind::Reach,
        TaskKind::Push,
        TaskKind::PushDisc,
        TaskKind::Pusht,
    ];

    pub fn name(self) -> &'static str {
        match self {
            TaskKind::Reach => "reach",
            TaskKind::Push => "push",
            TaskKind::PushDisc => "push_disc",
            TaskKind::Pusht => "pusht",
        }
    }

    fn build(self) -> Box<dyn Task> {
        match self {
            TaskKind::Reach => Box::new(reach::Reach::new()),
            TaskKind::Push => Box::new(push::Push::new()),
            TaskKind::PushDisc => Box::new(push::Push::with_success_distance(
                push::DISC_SUCCESS_DISTANCE,
            )),
            TaskKind::Pusht => Box::new(pusht::PushT::new()),
        }
    }

    /// The task called `name` (what a trajectory table's `task` column holds).
    pub fn named(name: &str) -> Option<TaskKind> {
        TaskKind::ALL.into_iter().find(|t| t.name() == name)
    }

    /// Whether `frame` shows the task solved, read from the pixels alone (see
    /// [`push::depicted_success`]; `first` is the episode's first frame); `None` for tasks
    /// without such a reading, or when the frame does not show the objects.
    pub fn depicted_success(self, first: &[u8], frame: &[u8], size: usize) -> Option<bool> {
        match self {
            TaskKind::Push => push::depicted_success(first, frame, size, push::SUCCESS_DISTANCE),
            TaskKind::PushDisc => {
                push::depicted_success(first, frame, size, push::DISC_SUCCESS_DISTANCE)
            }
            TaskKind::Reach | TaskKind::Pusht => None,
        }
    }

    /// Whether any of an episode's `frames` shows the task solved ([`Self::depicted_success`]
    /// with its first frame `first`); `None` when no frame can be read. Reads every frame it
    /// is given, so a caller can hand it a `take(n)` of a longer iterator and stay aligned.
    pub fn episode_shows_success<'a>(
        self,
        first: &[u8],
        frames: impl IntoIterator<Item = &'a [u8]>,
        size: usize,
    ) -> Option<bool> {
        frames
            .into_iter()
            .map(|f| self.depicted_success(first, f, size))
            .fold(None, |seen, shown| match (seen, shown) {
                (Some(true), _) | (_, Some(true)) => Some(true),
                (Some(false), _) | (_, Some(false)) => Some(false),
                (None, None) => None,
            })
    }

    /// A potential for dense progress rewards, from the task's state vector (its
    /// `state_names` order): higher is closer to success. `r = phi(s') - phi(s)` shapes the
    /// sparse success reward without changing which policies are optimal (Ng et al., 1999).
    /// Push: minus the block's distance to the goal and half the agent's distance to the
    /// block; PushT: the same of its pose error ([`pusht::progress_of`]); `None` for tasks
    /// without one or a state of another length.
    pub fn progress(self, state: &[f32]) -> Option<f32> {
        match (self, state) {
            (TaskKind::Push | TaskKind::PushDisc, [ax, ay, bx, by, _, gx, gy]) => {
                let block_goal = ((bx - gx).powi(2) + (by - gy).powi(2)).sqrt();
                let agent_block = ((ax - bx).powi(2) + (ay - by).powi(2)).sqrt();
                Some(-(block_goal + 0.5 * agent_block))
            }
            (TaskKind::Pusht, _) => pusht::progress_of(state),
            _ => None,
        }
    }

    /// Whether `state` (in the task's `state_names` order) is solved by the task's own rule,
    /// for a judge that reads the state from a frame; `None` for tasks without such a rule or
    /// a state of another length.
    pub fn solved(self, state: &[f32]) -> Option<bool> {
        self.solved_within(state, 1.0)
    }

    /// [`Self::solved`] with the success distance scaled by `fraction` (below 1: stricter;
    /// PushT: the coverage short of full scaled so, [`pusht::solved_within`]).
    pub fn solved_within(self, state: &[f32], fraction: f32) -> Option<bool> {
        match self {
            TaskKind::Pusht => pusht::solved_within(state, fraction),
            _ => Some(self.goal_distance(state)? < fraction * self.success_distance()?),
        }
    }

    /// The [`Self::goal_distance`] below which the task is solved; `None` for tasks whose
    /// success is not such a rule.
    pub fn success_distance(self) -> Option<f32> {
        match self {
            TaskKind::Push => Some(push::SUCCESS_DISTANCE),
            TaskKind::PushDisc => Some(push::DISC_SUCCESS_DISTANCE),
            TaskKind::Reach | TaskKind::Pusht => None,
        }
    }

    /// How far the state is from the goal: on the push tasks the block's centre to the goal's,
    /// the distance their success rule ([`Self::solved`]) judges; on PushT, whose rule is a
    /// coverage, the block's pose error in world units ([`pusht::pose_cost`]); `None` for
    /// tasks without one or a state of another length.
    pub fn goal_distance(self, state: &[f32]) -> Option<f32> {
        match (self, state) {
            (TaskKind::Push | TaskKind::PushDisc, [_, _, bx, by, _, gx, gy]) => {
                Some(v2::dist([*bx, *by], [*gx, *gy]))
            }
            (TaskKind::Pusht, _) => pusht::block_pose_of(state).map(|p| pusht::pose_cost(p) as f32),
            _ => None,
        }
    }

    /// [`Self::progress`] read from a frame's pixels ([`push::depicted_progress`]); `None` for
    /// tasks without a reader or where the frame does not show every object.
    pub fn depicted_progress(self, first: &[u8], frame: &[u8], size: usize) -> Option<f32> {
        match self {
            TaskKind::Push | TaskKind::PushDisc => push::depicted_progress(first, frame, size),
            _ => None,
        }
    }

    /// The revision of the task where what it computes has changed since the first: its
    /// scripted expert or its rules on the state. The stages that make a task's episodes put it
    /// into their fingerprints, so everything computed from them (the reward model's progress
    /// target and state metrics too) follows. PushT: 2, the push planner; 3, its rules on the
    /// state vector ([`pusht::solved_within`], [`pusht::progress_of`]). Reach and push: 2, the
    /// pusher kept inside the walls (before, a kinematic pusher passed through them and could
    /// leave the arena).
    pub fn revision(self) -> Option<u32> {
        match self {
            TaskKind::Pusht => Some(3),
            TaskKind::Reach | TaskKind::Push | TaskKind::PushDisc => Some(2),
        }
    }

    /// The episode length used when a pipeline does not set one.
    pub fn default_max_steps(self) -> u32 {
        match self {
            TaskKind::Reach | TaskKind::Push | TaskKind::PushDisc => 50,
            TaskKind::Pusht => 300,
        }
    }
}

/// What a task must provide. Tasks own their physics and know how to draw themselves.
pub trait Task: Send {
    /// World units shown across the frame.
    fn extent(&self) -> f32;
    /// Control rate of one `apply`.
    fn fps(&self) -> f32;
    fn reset(&mut self, rng: &mut Pcg64);
    /// Advances one control step under `action` (already clipped to the bounds).
    fn apply(&mut self, action: &[f32]);
    fn state(&self) -> Vec<f32>;
    fn state_names(&self) -> Vec<&'static str>;
    fn action_names(&self) -> Vec<&'static str>;
    fn action_bounds(&self) -> (Vec<f32>, Vec<f32>);
    fn success(&self) -> bool;
    /// Dense tasks (PushT) shape the reward; the others pay 1 on success.
    fn reward(&self) -> f32 {
        if self.success() { 1.0 } else { 0.0 }
    }
    /// Reward and success in one call, for tasks where both come from the same computation.
    fn outcome(&self) -> (f32, bool) {
        (self.reward(), self.success())
    }
    fn draw(&self, canvas: &mut Canvas);
    /// The scripted expert's action in the current state (it reads the privileged state).
    fn expert(&self) -> Vec<f32>;
}

/// How to build an environment.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize, JsonSchema)]
pub struct EnvConfig {
    pub task: TaskKind,
    /// Frames are `image_size` x `image_size` RGB.
    pub image_size: u32,
    /// Episodes end after this many steps (or on success).
    pub max_steps: u32,
}

/// What a policy sees.
#[derive(Clone, Debug, PartialEq)]
pub struct Observation {
    /// Packed RGB, row-major, `image_size * image_size * 3` bytes.
    pub image: Vec<u8>,
    pub state: Vec<f32>,
}

/// The result of one step.
#[derive(Clone, Debug, PartialEq)]
pub struct StepOutcome {
    pub observation: Observation,
    pub reward: f32,
    pub success: bool,
    /// Success or the step limit.
    pub done: bool,
}

/// Shapes of an environment's data.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct EnvSpec {
    /// The task's name (the trajectory table's `task` column).
    pub task: String,
    pub image_size: u32,
    pub fps: f32,
    pub max_steps: u32,
    pub state_names: Vec<String>,
    pub action_names: Vec<String>,
    pub action_low: Vec<f32>,
    pub action_high: Vec<f32>,
}

/// A task with a renderer and an episode clock.
pub struct Env {
    config: EnvConfig,
    task: Box<dyn Task>,
    canvas: Canvas,
    steps: u32,
    low: Vec<f32>,
    high: Vec<f32>,
}

impl Env {
    pub fn new(config: EnvConfig) -> Env {
        let task = config.task.build();
        let (low, high) = task.action_bounds();
        Env {
            canvas: Canvas::new(config.image_size, task.extent()),
            config,
            task,
            steps: 0,
            low,
            high,
        }
    }

    pub fn spec(&self) -> EnvSpec {
        EnvSpec {
            task: self.config.task.name().to_owned(),
            image_size: self.config.image_size,
            fps: self.task.fps(),
            max_steps: self.config.max_steps,
            state_names: self
                .task
                .state_names()
                .into_iter()
                .map(String::from)
                .collect(),
            action_names: self
                .task
                .action_names()
                .into_iter()
                .map(String::from)
                .collect(),
            action_low: self.low.clone(),
            action_high: self.high.clone(),
        }
    }

    /// Starts an episode; everything random about it comes from `seed`.
    pub fn reset(&mut self, seed: u64) -> Observation {
        let mut rng = Pcg64::seed_from_u64(seed);
        self.task.reset(&mut rng);
        self.steps = 0;
        self.observe()
    }

    pub fn step(&mut self, action: &[f32]) -> StepOutcome {
        let clipped = self.clip(action);
        self.task.apply(&clipped);
        self.steps += 1;
        let (reward, success) = self.task.outcome();
        StepOutcome {
            observation: self.observe(),
            reward,
            success,
            done: success || self.steps >= self.config.max_steps,
        }
    }

    /// Clips an action into the task's bounds; NaN becomes the middle of the range.
    pub fn clip(&self, action: &[f32]) -> Vec<f32> {
        clip(&self.low, &self.high, action)
    }

    pub fn expert_action(&self) -> Vec<f32> {
        self.task.expert()
    }

    pub fn success(&self) -> bool {
        self.task.success()
    }

    fn observe(&mut self) -> Observation {
        self.task.draw(&mut self.canvas);
        let mut image = Vec::new();
        self.canvas.write_rgb(&mut image);
        Observation {
            image,
            state: self.task.state(),
        }
    }
}

/// Clips an action into `low..=high`; NaN (or a missing number) becomes the middle.
pub fn clip(low: &[f32], high: &[f32], action: &[f32]) -> Vec<f32> {
    (0..low.len())
        .map(|i| {
            let a = action.get(i).copied().unwrap_or(f32::NAN);
            if a.is_nan() {
                (low[i] + high[i]) / 2.0
            } else {
                a.clamp(low[i], high[i])
            }
        })
        .collect()
}

/// A pipeline's task: a built-in one by name (`task: push_disc`), or a Gymnasium environment
/// (`task: {gym: ..., kwargs: {...}}`).
#[derive(Clone, Debug, PartialEq, Serialize, JsonSchema)]
#[serde(untagged)]
pub enum TaskSpec {
    Builtin(TaskKind),
    Gym(Box<gym::GymTask>),
}

impl<'de> Deserialize<'de> for TaskSpec {
    /// A string is a built-in task, a map a Gymnasium one; errors inside the map keep their
    /// path (an untagged enum would say only that no variant matched).
    fn deserialize<D: serde::Deserializer<'de>>(d: D) -> Result<Self, D::Error> {
        struct Visit;
        impl<'de> serde::de::Visitor<'de> for Visit {
            type Value = TaskSpec;
            fn expecting(&self, f: &mut std::fmt::Formatter) -> std::fmt::Result {
                f.write_str("a built-in task's name or a map with `gym:` (a Gymnasium environment)")
            }
            fn visit_str<E: serde::de::Error>(self, v: &str) -> Result<TaskSpec, E> {
                TaskKind::deserialize(serde::de::value::StrDeserializer::<E>::new(v))
                    .map(TaskSpec::Builtin)
            }
            fn visit_map<M: serde::de::MapAccess<'de>>(self, m: M) -> Result<TaskSpec, M::Error> {
                gym::GymTask::deserialize(serde::de::value::MapAccessDeserializer::new(m))
                    .map(|task| TaskSpec::Gym(Box::new(task)))
            }
        }
        d.deserialize_any(Visit)
    }
}

impl TaskSpec {
    /// The built-in task, if it is one.
    pub fn builtin(&self) -> Option<TaskKind> {
        match self {
            TaskSpec::Builtin(task) => Some(*task),
            TaskSpec::Gym(_) => None,
        }
    }

    /// The trajectory table's `task` name.
    pub fn name(&self) -> String {
        match self {
            TaskSpec::Builtin(task) => task.name().to_owned(),
            TaskSpec::Gym(task) => task.name(),
        }
    }

    /// A built-in task's revision ([`TaskKind::revision`]); a Gymnasium task's code is
    /// versioned by its packages ([`Self::environment`]).
    pub fn revision(&self) -> Option<u32> {
        self.builtin().and_then(TaskKind::revision)
    }

    /// What a Gymnasium task's episodes depend on outside this binary: the versions of the
    /// Python packages that define it, read from a worker started for it (so `flywheel plan`
    /// says when the environment cannot be made). `None` for a built-in task.
    pub fn environment(&self) -> Result<Option<serde_json::Value>, String> {
        match self {
            TaskSpec::Builtin(_) => Ok(None),
            TaskSpec::Gym(task) => task.environment().map(Some),
        }
    }

    /// The episode length when a pipeline sets none: the built-in task's, 50 for a
    /// Gymnasium task (World4RL's episodes).
    pub fn default_max_steps(&self) -> u32 {
        match self {
            TaskSpec::Builtin(task) => task.default_max_steps(),
            TaskSpec::Gym(_) => 50,
        }
    }

    /// Where this task's episodes run, with frames of `image_size` and episodes of at most
    /// `max_steps` (default [`Self::default_max_steps`]).
    pub fn world(&self, image_size: u32, max_steps: Option<u32>) -> World {
        let max_steps = max_steps.unwrap_or(self.default_max_steps());
        match self {
            TaskSpec::Builtin(task) => World::Builtin(EnvConfig {
                task: *task,
                image_size,
                max_steps,
            }),
            TaskSpec::Gym(task) => World::Gym {
                task: task.clone(),
                image_size,
                max_steps,
            },
        }
    }
}

/// Where episodes run: the built-in simulator, or a Gymnasium environment in Python workers.
#[derive(Clone, Debug, PartialEq)]
pub enum World {
    Builtin(EnvConfig),
    Gym {
        task: Box<gym::GymTask>,
        image_size: u32,
        max_steps: u32,
    },
}

impl World {
    pub fn image_size(&self) -> u32 {
        match self {
            World::Builtin(config) => config.image_size,
            World::Gym { image_size, .. } => *image_size,
        }
    }

    pub fn max_steps(&self) -> u32 {
        match self {
            World::Builtin(config) => config.max_steps,
            World::Gym { max_steps, .. } => *max_steps,
        }
    }

    /// The built-in simulator's configuration, if the episodes run there.
    pub fn builtin(&self) -> Option<EnvConfig> {
        match self {
            World::Builtin(config) => Some(*config),
            World::Gym { .. } => None,
        }
    }

    /// The shapes of the environment's data (a Gymnasium task's from its [`gym::probe`]).
    pub fn spec(&self) -> Result<EnvSpec, gym::GymError> {
        match self {
            World::Builtin(config) => Ok(Env::new(*config).spec()),
            World::Gym {
                task,
                image_size,
                max_steps,
            } => {
                let spec = gym::probe(task, Some(*image_size))?;
                Ok(EnvSpec {
                    task: task.name(),
                    image_size: *image_size,
                    fps: spec.fps,
                    max_steps: *max_steps,
                    state_names: (0..spec.state_dim).map(|i| format!("obs_{i}")).collect(),
                    action_names: (0..spec.action_low.len())
                        .map(|i| format!("action_{i}"))
                        .collect(),
                    action_low: spec.action_low,
                    action_high: spec.action_high,
                })
            }
        }
    }
}

/// Episode seeds of a split: three disjoint streams. Data collection draws from `train`;
/// every choice (held-out fidelity data, reward-model metrics, hyper-parameters, ablations)
/// is made on `validation`; reported figures come from `test`, which no choice looks at.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize, JsonSchema)]
#[serde(rename_all = "lowercase")]
pub enum Split {
    Train,
    /// Written `eval` before the test split existed; those seeds are the validation split.
    #[serde(alias = "eval")]
    Validation,
    Test,
}

impl Split {
    pub fn name(self) -> &'static str {
        match self {
            Split::Train => "train",
            Split::Validation => "validation",
            Split::Test => "test",
        }
    }
}

/// The seed of episode `index` of `split` under a pipeline `seed` (splitmix64 of the three).
pub fn episode_seed(seed: u64, split: Split, index: u64) -> u64 {
    let tag = match split {
        Split::Train => crate::seed::TRAIN,
        Split::Validation => crate::seed::VALIDATION,
        Split::Test => crate::seed::TEST,
    };
    crate::seed::mix(seed, tag, index)
}

/// 2-D helpers shared by the tasks and their experts.
pub(crate) mod v2 {
    pub fn sub(a: [f32; 2], b: [f32; 2]) -> [f32; 2] {
        [a[0] - b[0], a[1] - b[1]]
    }
    pub fn add(a: [f32; 2], b: [f32; 2]) -> [f32; 2] {
        [a[0] + b[0], a[1] + b[1]]
    }
    pub fn scale(a: [f32; 2], s: f32) -> [f32; 2] {
        [a[0] * s, a[1] * s]
    }
    pub fn dot(a: [f32; 2], b: [f32; 2]) -> f32 {
        a[0] * b[0] + a[1] * b[1]
    }
    pub fn cross(a: [f32; 2], b: [f32; 2]) -> f32 {
        a[0] * b[1] - a[1] * b[0]
    }
    pub fn norm(a: [f32; 2]) -> f32 {
        dot(a, a).sqrt()
    }
    pub fn unit(a: [f32; 2]) -> [f32; 2] {
        let n = norm(a);
        if n < 1e-9 {
            [0.0, 0.0]
        } else {
            scale(a, 1.0 / n)
        }
    }
    pub fn perp(a: [f32; 2]) -> [f32; 2] {
        [-a[1], a[0]]
    }
    pub fn dist(a: [f32; 2], b: [f32; 2]) -> f32 {
        norm(sub(a, b))
    }
    pub fn wrap_angle(a: f32) -> f32 {
        let two_pi = std::f32::consts::TAU;
        let w = (a + std::f32::consts::PI).rem_euclid(two_pi) - std::f32::consts::PI;
        if w.is_finite() { w } else { 0.0 }
    }
}
