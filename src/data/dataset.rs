//! What every reader of a foreign format produces and shares: a [`Dataset`] in memory, the
//! [`Options`] every source takes, and recorded [`Step`]s turned into our episodes and their
//! metadata. The readers (`lerobot`, `mcap`) and `ingest` depend on this file, not on each
//! other.

use schemars::JsonSchema;
use serde::{Deserialize, Serialize};

use std::path::Path;

use super::trajectory::{DataError, DatasetMeta, Episode, Frame, ImageEncoding};

/// A dataset in memory: what every reader returns and every writer takes.
#[derive(Clone, Debug, PartialEq)]
pub struct Dataset {
    pub meta: DatasetMeta,
    pub episodes: Vec<Episode>,
    /// For sources resampled to a fixed rate (MCAP): how the grid met the camera's frames.
    pub alignment: Option<Alignment>,
}

impl Dataset {
    /// Keeps only the state fields `names`, in that order, e.g. `agent_x, agent_y` for
    /// LeRobot's PushT layout (its `observation.state` is the agent's position). A name the
    /// dataset lacks is refused, naming the ones it has (`source` names the dataset).
    pub fn keep_state(&mut self, names: &[String], source: &Path) -> Result<(), DataError> {
        let have = &self.meta.state_names;
        let picks = names
            .iter()
            .map(|name| {
                have.iter()
                    .position(|h| h == name)
                    .ok_or_else(|| DataError::Invalid {
                        path: source.to_path_buf(),
                        message: format!("no state field `{name}`; its state is {have:?}"),
                    })
            })
            .collect::<Result<Vec<usize>, DataError>>()?;
        for frame in self.episodes.iter_mut().flat_map(|e| e.frames.iter_mut()) {
            frame.state = picks
                .iter()
                .map(|&i| frame.state.get(i).copied().unwrap_or(f32::NAN))
                .collect();
        }
        self.meta.state_names = names.to_vec();
        Ok(())
    }
}

/// How the fixed-rate grid met the camera's frames, over every episode: how many frames it
/// spans, how many of those no tick took (dropped), and how many ticks repeat the frame the
/// tick before took (duplicated: the camera skipped a beat or runs slower than the rate).
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub struct Alignment {
    pub frames: usize,
    pub dropped: usize,
    pub duplicated: usize,
    /// The longest time between two camera frames inside one episode, in ns.
    pub widest_gap_ns: u64,
    /// The grid's period, in ns (the longest, over merged sources).
    pub period_ns: u64,
}

impl Alignment {
    /// Counts one episode's ticks, given the camera frame each took (in time order).
    pub(crate) fn add(&mut self, picked: &[usize]) {
        let (Some(&first), Some(&last)) = (picked.first(), picked.last()) else {
            return;
        };
        let spanned = last.saturating_sub(first) + 1;
        let mut taken = picked.to_vec();
        taken.dedup();
        self.frames += spanned;
        self.dropped += spanned.saturating_sub(taken.len());
        self.duplicated += picked.windows(2).filter(|w| w[0] == w[1]).count();
    }

    /// Sums two sources' counts.
    pub fn merged(self, other: Alignment) -> Alignment {
        Alignment {
            frames: self.frames + other.frames,
            dropped: self.dropped + other.dropped,
            duplicated: self.duplicated + other.duplicated,
            widest_gap_ns: self.widest_gap_ns.max(other.widest_gap_ns),
            period_ns: self.period_ns.max(other.period_ns),
        }
    }

    /// A warning when an episode spans a pause in the camera stream longer than a second and
    /// ten of the grid's periods: likely two episodes read as one (`episodes.gap` splits them),
    /// their ticks across the pause holding or repeating one frame.
    pub fn gap_warning(&self) -> Option<String> {
        let limit = (10 * self.period_ns).max(1_000_000_000);
        (self.widest_gap_ns > limit).then(|| {
            format!(
                "an episode spans a {:.1} s pause in the camera stream (the grid ticks every \
                 {:.3} s): if it holds two episodes, `--map episodes.gap=SECONDS` splits them",
                self.widest_gap_ns as f64 / 1e9,
                self.period_ns as f64 / 1e9
            )
        })
    }
}

/// What applies to every source.
#[derive(Clone, Debug, Default, Deserialize, Serialize, JsonSchema)]
#[serde(deny_unknown_fields)]
pub struct Options {
    /// Resize every frame to `[height, width]` (default: keep the recorded size, which must
    /// then be the same in every source).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub image_size: Option<[u32; 2]>,
    /// The `policy` column of ingested episodes (default: the source's format, e.g. `lerobot`).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub policy: Option<String>,
}

impl Options {
    pub(crate) fn policy_or(&self, format: &str) -> String {
        self.policy.clone().unwrap_or_else(|| format.to_owned())
    }
}

/// One recorded step of a foreign format: an observation and the action taken in it, with
/// what followed.
#[derive(Clone, Debug, PartialEq)]
pub struct Step {
    pub image: super::frames::Rgb,
    pub state: Vec<f32>,
    pub action: Vec<f32>,
    pub reward: f32,
    pub success: bool,
}

/// Our episode from recorded steps. Formats like LeRobot keep no final observation, so the
/// last recorded step becomes the terminal row (its frame kept, its action dropped, its
/// `success` standing for the state the episode ended in): N steps give N - 1 transitions.
pub fn episode_from_steps(
    index: i64,
    task: &str,
    policy: &str,
    fps: f32,
    mut steps: Vec<Step>,
) -> Episode {
    let last = steps.len().saturating_sub(1);
    // The last transition leads to the terminal frame: it succeeded if that frame shows success.
    if last >= 1 && steps[last].success {
        steps[last - 1].success = true;
        steps[last - 1].reward = steps[last - 1].reward.max(steps[last].reward);
    }
    let action_len = steps.first().map_or(0, |s| s.action.len());
    let frames: Vec<Frame> = steps
        .into_iter()
        .enumerate()
        .map(|(i, s)| {
            let terminal = i == last;
            Frame {
                image: s.image.pixels,
                state: s.state,
                action: if terminal {
                    vec![0.0; action_len]
                } else {
                    s.action
                },
                reward: if terminal { 0.0 } else { s.reward },
                done: i + 1 >= last,
                success: s.success,
                terminal,
            }
        })
        .collect();
    Episode {
        index,
        task: task.to_owned(),
        policy: policy.to_owned(),
        seed: 0,
        fps,
        success: frames.iter().any(|f| f.success),
        frames,
    }
}

/// Per-dimension action bounds over every transition (the world model's action encoding
/// takes its bins from them).
pub fn action_bounds(episodes: &[Episode], dims: usize) -> (Vec<f32>, Vec<f32>) {
    let mut low = vec![f32::INFINITY; dims];
    let mut high = vec![f32::NEG_INFINITY; dims];
    for frame in episodes.iter().flat_map(|e| e.transitions()) {
        for (d, &a) in frame.action.iter().enumerate().take(dims) {
            if a.is_finite() {
                low[d] = low[d].min(a);
                high[d] = high[d].max(a);
            }
        }
    }
    for d in 0..dims {
        if low[d] > high[d] {
            (low[d], high[d]) = (-1.0, 1.0);
        } else if low[d] == high[d] {
            // A constant action still needs a non-empty range to encode.
            (low[d], high[d]) = (low[d] - 1.0, high[d] + 1.0);
        }
    }
    (low, high)
}

/// The metadata of an ingested dataset, with bounds and frame size taken from its episodes.
pub fn ingested_meta(
    episodes: &[Episode],
    [height, width]: [u32; 2],
    fps: f32,
    state_names: Vec<String>,
    action_names: Vec<String>,
) -> DatasetMeta {
    let (action_low, action_high) = action_bounds(episodes, action_names.len());
    let mut tasks: Vec<String> = episodes.iter().map(|e| e.task.clone()).collect();
    tasks.sort();
    tasks.dedup();
    DatasetMeta {
        version: 1,
        image_height: height,
        image_width: width,
        image_encoding: ImageEncoding::Png,
        fps,
        state_names,
        action_names,
        action_low,
        action_high,
        tasks,
    }
}

#[cfg(test)]
pub(crate) mod tests {
    use super::*;
    use crate::data::frames::Rgb;

    /// A one-pixel step with a one-dimensional action (shared with the trajectory tests).
    pub(crate) fn step(action: f32, success: bool) -> Step {
        Step {
            image: Rgb {
                width: 1,
                height: 1,
                pixels: vec![1, 2, 3],
            },
            state: vec![],
            action: vec![action],
            reward: f32::from(u8::from(success)),
            success,
        }
    }

    /// The metadata of [`step`]'s episodes.
    pub(crate) fn one_pixel_meta(episodes: &[Episode]) -> DatasetMeta {
        ingested_meta(episodes, [1, 1], 10.0, vec![], vec!["x".into()])
    }

    #[test]
    fn the_last_step_becomes_the_terminal_row() {
        let e = episode_from_steps(
            0,
            "t",
            "p",
            10.0,
            vec![step(0.5, false), step(-0.5, false), step(0.25, true)],
        );
        assert_eq!(e.frames.len(), 3);
        assert_eq!(e.transitions().count(), 2);
        let last = &e.frames[2];
        assert!(last.terminal && last.done && last.success && last.action == vec![0.0]);
        assert!(e.frames[1].done && !e.frames[0].done);
        assert!(
            e.frames[1].success && e.frames[1].reward == 1.0,
            "the last transition succeeded"
        );
        assert!(e.success);
        let (low, high) = action_bounds(&[e], 1);
        assert_eq!((low, high), (vec![-0.5], vec![0.5]));
    }
}
