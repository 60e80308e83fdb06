//! Rerun recordings (`.rrd`) of what the flywheel produces, saved into artifacts. The entity
//! layout is stable (see ARCHITECTURE.md): per episode `episode/<index>/real/camera`,
//! `.../action`, `.../reward`, `.../success`, on the `frame_index` timeline and a global `step`
//! timeline. Each recording is named `flywheel <stage>`; the imagined-beside-real one carries
//! its layout (a blueprint: a grid of square-ish cells, each real frame beside its imagined
//! one, the side panels collapsed).

pub mod report;

use std::path::Path;

use crate::data::trajectory::{DatasetMeta, Episode};

#[derive(Debug, thiserror::Error)]
#[error("{}: {message}", path.display())]
pub struct VizError {
    path: std::path::PathBuf,
    message: String,
}

/// Where recordings also stream, live, when `flywheel run --connect` set it.
static LIVE: std::sync::OnceLock<rerun::external::re_uri::ProxyUri> = std::sync::OnceLock::new();

/// Why `--connect` cannot stream to a viewer.
#[derive(Debug, thiserror::Error)]
pub enum ConnectError {
    #[error("already streaming to a viewer")]
    Twice,
    #[error("{0} is not a viewer's proxy address (rerun+http://HOST:PORT/proxy)")]
    NotAProxy(String),
    #[error("{url}: {message}")]
    Address { url: String, message: String },
    #[error(
        "{0}: no Rerun viewer is listening there; start one with `rerun` (it listens on 9876) \
         or run without --connect"
    )]
    NoViewer(String),
}

/// Streams every recording made from now on to a running viewer too, at `url`
/// (`rerun+http://HOST:PORT/proxy`, what `rerun` prints when it starts), besides saving it.
pub fn connect(url: &str) -> Result<(), ConnectError> {
    use rerun::external::re_uri::RedapUri;
    match url.parse::<RedapUri>() {
        Ok(RedapUri::Proxy(uri)) => {
            listening(url)?;
            LIVE.set(uri).map_err(|_| ConnectError::Twice)
        }
        Ok(_) => Err(ConnectError::NotAProxy(url.to_owned())),
        Err(e) => Err(ConnectError::Address {
            url: url.to_owned(),
            message: e.to_string(),
        }),
    }
}

/// Whether something listens at the URL's host and port: without a viewer, a run would
/// otherwise wait out a connection timeout in every stage.
fn listening(url: &str) -> Result<(), ConnectError> {
    use std::net::ToSocketAddrs;
    let authority = url
        .split_once("://")
        .map_or(url, |(_, rest)| rest)
        .split('/')
        .next()
        .unwrap_or_default();
    let addresses: Vec<_> = authority
        .to_socket_addrs()
        .map_err(|e| ConnectError::Address {
            url: url.to_owned(),
            message: e.to_string(),
        })?
        .collect();
    let timeout = std::time::Duration::from_secs(2);
    if addresses
        .iter()
        .any(|a| std::net::TcpStream::connect_timeout(a, timeout).is_ok())
    {
        Ok(())
    } else {
        Err(ConnectError::NoViewer(url.to_owned()))
    }
}

/// A recording saved to a file and, with `connect`, mirrored to a live viewer. The file is
/// the artifact, so its errors fail the stage; the live copy is a convenience, so a viewer
/// that went away costs a warning, not the run.
struct Recording {
    file: rerun::RecordingStream,
    live: Option<rerun::RecordingStream>,
    path: std::path::PathBuf,
}

impl Recording {
    fn err(&self, e: &dyn std::fmt::Display) -> VizError {
        VizError {
            path: self.path.clone(),
            message: e.to_string(),
        }
    }

    fn log<AS: ?Sized + rerun::AsComponents>(
        &self,
        entity: impl Into<rerun::EntityPath>,
        value: &AS,
    ) -> Result<(), VizError> {
        let entity = entity.into();
        if let Some(live) = &self.live {
            let _ = live.log(entity.clone(), value);
        }
        self.file.log(entity, value).map_err(|e| self.err(&e))
    }

    fn set_time_sequence(&self, timeline: &'static str, sequence: i64) {
        if let Some(live) = &self.live {
            live.set_time_sequence(timeline, sequence);
        }
        self.file.set_time_sequence(timeline, sequence);
    }

    fn finish(self) -> Result<(), VizError> {
        if let Some(live) = &self.live
            && let Err(e) = live.flush_blocking()
        {
            eprintln!("warning: live viewer: {e} (the recording is still saved)");
        }
        self.file.flush_blocking().map_err(|e| self.err(&e))
    }
}

/// A recording saved to `path` (and streamed live with `--connect`), named after the stage
/// `name` that makes it, laid out by `layout` where one is given (the viewer's own heuristic
/// otherwise).
fn recording(
    path: &Path,
    name: &str,
    layout: Option<&dyn Fn() -> rerun::blueprint::Blueprint>,
) -> Result<Recording, VizError> {
    let err = |e: &dyn std::fmt::Display| VizError {
        path: path.to_path_buf(),
        message: e.to_string(),
    };
    let builder = || {
        let builder = rerun::RecordingStreamBuilder::new("flywheel")
            .recording_id(format!("flywheel-{name}"))
            .recording_name(format!("flywheel {name}"));
        match layout {
            Some(layout) => builder.with_blueprint(layout()),
            None => builder,
        }
    };
    let file = builder().save(path).map_err(|e| err(&e))?;
    // The builder's name does not reach a file sink in this SDK; sent as a property it does.
    file.send_recording_name(format!("flywheel {name}"))
        .map_err(|e| err(&e))?;
    let live = match LIVE.get() {
        Some(uri) => {
            let live = builder()
                .set_sinks((rerun::sink::GrpcSink::new(uri.clone()),))
                .map_err(|e| err(&e))?;
            live.send_recording_name(format!("flywheel {name}"))
                .map_err(|e| err(&e))?;
            Some(live)
        }
        None => None,
    };
    // Wall-clock time would make two identical runs give different recordings.
    file.set_log_time_enabled(false);
    if let Some(live) = &live {
        live.set_log_time_enabled(false);
    }
    Ok(Recording {
        file,
        live,
        path: path.to_path_buf(),
    })
}

/// Which camera entity episode frames are logged under.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Camera {
    /// Frames of the ground-truth simulator or a recording.
    Real,
    /// Frames the world model imagined.
    Imagined,
}

impl Camera {
    fn entity(self) -> &'static str {
        match self {
            Camera::Real => "real/camera",
            Camera::Imagined => "imagined/camera",
        }
    }
}

/// Logs groups of episodes (camera frames, actions, rewards, success) and saves them to
/// `path`. Each group's episodes go under `<group>/episode/<index>/` (just `episode/<index>/`
/// for an empty group name), so one recording can hold several policies or iterations.
pub fn save_episodes(
    path: &Path,
    name: &str,
    meta: &DatasetMeta,
    groups: &[(String, Vec<Episode>)],
    camera: Camera,
) -> Result<(), VizError> {
    let rec = recording(path, name, None)?;
    let mut step = 0i64;
    for (group, episodes) in groups {
        for e in episodes {
            let base = if group.is_empty() {
                format!("episode/{}", e.index)
            } else {
                format!("{group}/episode/{}", e.index)
            };
            for (i, f) in e.frames.iter().enumerate() {
                rec.set_time_sequence("frame_index", i as i64);
                rec.set_time_sequence("step", step);
                step += 1;
                let image = rerun::Image::from_rgb24(
                    f.image.clone(),
                    [meta.image_width, meta.image_height],
                );
                rec.log(format!("{base}/{}", camera.entity()), &image)?;
                if !f.terminal {
                    let action: Vec<f64> = f.action.iter().map(|&a| f64::from(a)).collect();
                    rec.log(format!("{base}/action"), &rerun::Scalars::new(action))?;
                }
                rec.log(
                    format!("{base}/reward"),
                    &rerun::Scalars::single(f64::from(f.reward)),
                )?;
                rec.log(
                    format!("{base}/success"),
                    &rerun::Scalars::single(if f.success { 1.0 } else { 0.0 }),
                )?;
            }
        }
    }
    rec.finish()
}

/// A learning curve as scalars on the `iteration` timeline.
pub fn save_curve(path: &Path, name: &str, entity: &str, values: &[f64]) -> Result<(), VizError> {
    save_curves(path, name, &[(entity.to_owned(), values.to_vec())])
}

/// Several learning curves (entity, values per iteration) in one recording.
pub fn save_curves(path: &Path, name: &str, series: &[(String, Vec<f64>)]) -> Result<(), VizError> {
    let rec = recording(path, name, None)?;
    for (entity, values) in series {
        for (i, v) in values.iter().enumerate() {
            rec.set_time_sequence("iteration", i as i64 + 1);
            rec.log(entity.as_str(), &rerun::Scalars::single(*v))?;
        }
    }
    rec.finish()
}

/// One episode's real frames beside the world model's open-loop prediction of them.
pub struct RolloutPair {
    pub episode: i64,
    /// Packed RGB u8 frames.
    pub real: Vec<Vec<u8>>,
    pub imagined: Vec<Vec<u8>>,
}

/// Imagined vs real frames on one `frame_index` timeline: `episode/<i>/real/camera` and
/// `episode/<i>/imagined/camera`, laid out as a grid of square-ish views ("episode N: real"
/// beside "episode N: imagined"), the viewer's side panels collapsed.
pub fn save_rollouts(
    path: &Path,
    name: &str,
    size: u32,
    pairs: &[RolloutPair],
) -> Result<(), VizError> {
    let layout = || {
        use rerun::blueprint::components::PanelState;
        use rerun::blueprint::{
            Blueprint, BlueprintPanel, ContainerLike, Grid, SelectionPanel, Spatial2DView,
            TimePanel,
        };
        let views: Vec<ContainerLike> = pairs
            .iter()
            .flat_map(|pair| {
                ["real", "imagined"].map(|which| -> ContainerLike {
                    Spatial2DView::new(format!("episode {}: {which}", pair.episode))
                        .with_origin(format!("episode/{}/{which}", pair.episode))
                        .into()
                })
            })
            .collect();
        // Square frames fill square cells: the pairs per row that make the cells nearest
        // square in a 16:9 window, each real frame beside its imagined one.
        let per_row = pairs_per_row(pairs.len(), 16.0 / 9.0);
        Blueprint::new(Grid::new(views).with_grid_columns(2 * per_row as u32))
            .with_blueprint_panel(BlueprintPanel::new().with_state(PanelState::Collapsed))
            .with_selection_panel(SelectionPanel::new().with_state(PanelState::Collapsed))
            .with_time_panel(TimePanel::new().with_state(PanelState::Collapsed))
    };
    let rec = recording(path, name, Some(&layout))?;
    for pair in pairs {
        let base = format!("episode/{}", pair.episode);
        for (which, frames) in [("real", &pair.real), ("imagined", &pair.imagined)] {
            for (i, f) in frames.iter().enumerate() {
                rec.set_time_sequence("frame_index", i as i64);
                rec.log(
                    format!("{base}/{which}/camera"),
                    &rerun::Image::from_rgb24(f.clone(), [size, size]),
                )?;
            }
        }
    }
    rec.finish()
}

/// How many real-beside-imagined pairs a row of the grid holds so that its cells, in a window
/// `aspect` (width / height) wide, are nearest square.
fn pairs_per_row(pairs: usize, aspect: f64) -> usize {
    (1..=pairs.max(1))
        .min_by(|&a, &b| {
            let off = |k: usize| {
                let rows = pairs.max(1).div_ceil(k) as f64;
                // A cell's width over its height.
                (aspect * rows / (2 * k) as f64).ln().abs()
            };
            off(a).total_cmp(&off(b))
        })
        .unwrap_or(1)
}

/// Rows of square RGB frames as one PNG, each frame scaled up 4x with a 2-pixel gutter, at
/// most `frames_per_row` frames per row: a look at rollouts without a viewer.
pub fn save_contact_sheet(
    path: &Path,
    size: usize,
    rows: &[Vec<Vec<u8>>],
    frames_per_row: usize,
) -> Result<(), VizError> {
    const SCALE: usize = 4;
    const GUTTER: usize = 2;
    let cell = size * SCALE + GUTTER;
    let columns = rows
        .iter()
        .map(|r| r.len().min(frames_per_row))
        .max()
        .unwrap_or(0);
    let (width, height) = (columns * cell + GUTTER, rows.len() * cell + GUTTER);
    let mut sheet = vec![255u8; width * height * 3];
    for (r, row) in rows.iter().enumerate() {
        for (c, frame) in row.iter().take(frames_per_row).enumerate() {
            for y in 0..size * SCALE {
                for x in 0..size * SCALE {
                    let src = ((y / SCALE) * size + x / SCALE) * 3;
                    let dst = ((r * cell + GUTTER + y) * width + c * cell + GUTTER + x) * 3;
                    if let Some(px) = frame.get(src..src + 3) {
                        sheet[dst..dst + 3].copy_from_slice(px);
                    }
                }
            }
        }
    }
    let error = |message: String| VizError {
        path: path.to_owned(),
        message,
    };
    let png = crate::data::trajectory::encode_png(&sheet, width as u32, height as u32)
        .map_err(|e| error(e.to_string()))?;
    std::fs::write(path, png).map_err(|e| error(e.to_string()))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_rollout_grid_keeps_its_cells_near_square() {
        // A 16:9 window: one pair a row until rows get flat, then more pairs side by side.
        let wide = 16.0 / 9.0;
        let cases = [(0, 1), (1, 1), (2, 1), (4, 2), (8, 3)];
        for (pairs, per_row) in cases {
            assert_eq!(pairs_per_row(pairs, wide), per_row, "{pairs} pairs");
        }
        // A tall window stacks them.
        assert_eq!(pairs_per_row(4, 0.5), 1);
    }

    #[test]
    fn a_contact_sheet_lays_frames_out_in_rows_scaled_up() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("sheet.png");
        let red = [200u8, 0, 0].repeat(4);
        let blue = [0u8, 0, 200].repeat(4);
        // Two rows of 2x2 frames; the second row is cut at two frames.
        let rows = vec![vec![red.clone()], vec![blue.clone(), red.clone(), blue]];
        save_contact_sheet(&path, 2, &rows, 2).unwrap();
        let (rgb, width, height) =
            crate::data::trajectory::decode_png(&std::fs::read(&path).unwrap()).unwrap();
        // Cells of 2 * 4 pixels plus a 2-pixel gutter, two columns and two rows.
        assert_eq!((width, height), (22, 22));
        let pixel = |x: usize, y: usize| &rgb[(y * 22 + x) * 3..(y * 22 + x) * 3 + 3];
        assert_eq!(pixel(0, 0), [255, 255, 255], "gutter");
        assert_eq!(pixel(2, 2), [200, 0, 0]);
        assert_eq!(pixel(9, 9), [200, 0, 0], "scaled 4x");
        assert_eq!(pixel(12, 2), [255, 255, 255], "the first row has one frame");
        assert_eq!(pixel(2, 12), [0, 0, 200]);
        assert_eq!(pixel(12, 12), [200, 0, 0]);
    }
}
