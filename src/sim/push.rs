//! `push`: push a square block onto a goal disc. The default flywheel task.
//!
//! World: the unit square with walls. The pusher is a kinematic disc driven by a velocity
//! command in [-1, 1]^2 (0.06 units per 10 Hz step at full speed), stopped at the walls; the block is a dynamic
//! square that moves only while pushed (velocities are zeroed each substep, the quasi-static
//! table top that PushT's pymunk space models with damping 0). Success: block centre within
//! 0.05 of the goal centre ([`SUCCESS_DISTANCE`], 1.6 px at 32x32); the `push_disc` variant
//! asks only that the centre be on the goal disc ([`DISC_SUCCESS_DISTANCE`], its radius 0.08,
//! 2.6 px), a success a 32x32 pixel model can draw. Sparse reward: 1 on success.

use rand::Rng;
use rand_pcg::Pcg64;
use rapier2d::prelude::*;

use super::Task;
use super::geometry;
use super::physics::World;
use super::reach::{FPS, SUBSTEP, add_pusher, drive, steer};
use super::render::Canvas;
use super::v2;

const AGENT_RADIUS: f32 = 0.05;
const BLOCK_HALF: f32 = 0.06;
const GOAL_RADIUS: f32 = 0.08;
/// `push`: the block's centre within this of the goal's.
pub const SUCCESS_DISTANCE: f32 = 0.05;
/// `push_disc`: the block's centre on the goal disc.
pub const DISC_SUCCESS_DISTANCE: f32 = GOAL_RADIUS;
const MAX_SPEED: f32 = super::reach::MAX_SPEED;
const GOAL_COLOUR: [u8; 3] = [110, 200, 110];
const BLOCK_COLOUR: [u8; 3] = [200, 70, 60];

pub struct Push {
    world: World,
    agent: RigidBodyHandle,
    block: RigidBodyHandle,
    goal: [f32; 2],
    success_distance: f32,
}

impl Push {
    /// The `push` task: success within [`SUCCESS_DISTANCE`].
    pub fn new() -> Push {
        Push::with_success_distance(SUCCESS_DISTANCE)
    }

    /// The same world, solved when the block's centre is within `success_distance` of the
    /// goal's.
    pub fn with_success_distance(success_distance: f32) -> Push {
        let mut world = World::new(SUBSTEP, 0.1);
        world.add_walls(0.0, 1.0, 0.1);
        let agent = add_pusher(&mut world, AGENT_RADIUS);
        let block = world.bodies.insert(
            RigidBodyBuilder::dynamic()
                .translation(Vector::new(0.3, 0.3))
                .can_sleep(false),
        );
        world.colliders.insert_with_parent(
            ColliderBuilder::cuboid(BLOCK_HALF, BLOCK_HALF)
                .density(10.0)
                .friction(0.3),
            block,
            &mut world.bodies,
        );
        Push {
            world,
            agent,
            block,
            goal: [0.5, 0.5],
            success_distance,
        }
    }

    fn agent(&self) -> [f32; 2] {
        self.world.pose(self.agent).0
    }
}

/// Whether a push frame (packed RGB, `size` x `size`) *shows* success by the task's own rule:
/// the block's centre, found by its colour, within `distance` of the goal's centre, found by its
/// colour in `first`, a frame of the same episode from before the block covers the goal (the
/// goal never moves). `None` when either is not in the picture.
///
/// This judges imagined frames without the reward model: where the two disagree, the reward
/// model is scoring something other than the outcome the world model pictures. It reads only
/// what [`Push`] draws and is meant for the built-in task's imagination, not for real cameras.
pub fn depicted_success(first: &[u8], frame: &[u8], size: usize, distance: f32) -> Option<bool> {
    let goal = centroid(first, size, is_goal)?;
    let block = centroid(frame, size, is_block)?;
    Some(v2::dist(goal, block) < distance)
}

/// The task's progress potential ([`crate::sim::TaskKind::progress`]) read from a push frame:
/// the agent's, block's and goal's centres found by their colours (the goal's in `first`).
/// `None` when one of them is not in the picture.
pub fn depicted_progress(first: &[u8], frame: &[u8], size: usize) -> Option<f32> {
    let goal = centroid(first, size, is_goal)?;
    let block = centroid(frame, size, is_block)?;
    let agent = centroid(frame, size, is_agent)?;
    Some(-(v2::dist(block, goal) + 0.5 * v2::dist(agent, block)))
}

fn is_agent(p: [i32; 3]) -> bool {
    let [r, g, b] = p;
    b > 150 && r < 130 && b - r > 80 && b - g > 50
}

/// Close enough to the goal's colour, and well away from the background's and the block's (a
/// drifted imagined frame blends colours; anti-aliased edges too).
fn is_goal(p: [i32; 3]) -> bool {
    let [r, g, b] = p;
    g > 160 && r < 170 && b < 170 && g - r > 40
}

fn is_block(p: [i32; 3]) -> bool {
    let [r, g, b] = p;
    r > 140 && g < 130 && b < 120 && r - g > 60
}

/// Mean position in the unit square of the pixels `keep` accepts; `None` under two of them.
fn centroid(frame: &[u8], size: usize, keep: fn([i32; 3]) -> bool) -> Option<[f32; 2]> {
    let (mut n, mut x, mut y) = (0usize, 0f64, 0f64);
    for (i, p) in frame.chunks_exact(3).take(size * size).enumerate() {
        if keep([i32::from(p[0]), i32::from(p[1]), i32::from(p[2])]) {
            n += 1;
            x += (i % size) as f64 + 0.5;
            y += (i / size) as f64 + 0.5;
        }
    }
    let scale = size as f64 * n as f64;
    (n >= 2).then(|| [(x / scale) as f32, (y / scale) as f32])
}

impl Default for Push {
    fn default() -> Self {
        Self::new()
    }
}

impl Task for Push {
    fn extent(&self) -> f32 {
        1.0
    }
    fn fps(&self) -> f32 {
        FPS
    }
    fn reset(&mut self, rng: &mut Pcg64) {
        let block = [rng.random_range(0.25..0.75), rng.random_range(0.25..0.75)];
        let goal = loop {
            let g = [rng.random_range(0.2..0.8), rng.random_range(0.2..0.8)];
            if v2::dist(g, block) > 0.25 {
                break g;
            }
        };
        let agent = loop {
            let a = [rng.random_range(0.1..0.9), rng.random_range(0.1..0.9)];
            if v2::dist(a, block) > BLOCK_HALF * 1.5 + AGENT_RADIUS + 0.02 {
                break a;
            }
        };
        let angle = rng.random_range(-std::f32::consts::FRAC_PI_4..std::f32::consts::FRAC_PI_4);
        self.world.set_pose(self.block, block, angle);
        self.world.halt(self.block);
        self.world.set_pose(self.agent, agent, 0.0);
        self.world.set_velocity(self.agent, [0.0, 0.0]);
        self.goal = goal;
    }
    fn apply(&mut self, action: &[f32]) {
        let (v, block) = ([action[0] * MAX_SPEED, action[1] * MAX_SPEED], self.block);
        drive(&mut self.world, self.agent, AGENT_RADIUS, v, |world| {
            world.halt(block);
            world.step();
        });
        self.world.halt(self.block);
    }
    fn state(&self) -> Vec<f32> {
        let a = self.agent();
        let (b, angle) = self.world.pose(self.block);
        vec![
            a[0],
            a[1],
            b[0],
            b[1],
            v2::wrap_angle(angle),
            self.goal[0],
            self.goal[1],
        ]
    }
    fn state_names(&self) -> Vec<&'static str> {
        vec![
            "agent_x",
            "agent_y",
            "block_x",
            "block_y",
            "block_angle",
            "goal_x",
            "goal_y",
        ]
    }
    fn action_names(&self) -> Vec<&'static str> {
        vec!["vx", "vy"]
    }
    fn action_bounds(&self) -> (Vec<f32>, Vec<f32>) {
        (vec![-1.0, -1.0], vec![1.0, 1.0])
    }
    fn success(&self) -> bool {
        v2::dist(self.world.pose(self.block).0, self.goal) < self.success_distance
    }
    fn draw(&self, canvas: &mut Canvas) {
        canvas.clear([235, 235, 228]);
        canvas.circle(self.goal, GOAL_RADIUS, GOAL_COLOUR);
        let (b, angle) = self.world.pose(self.block);
        let h = f64::from(BLOCK_HALF);
        let corners = geometry::transform(
            &[[-h, -h], [h, -h], [h, h], [-h, h]],
            [f64::from(b[0]), f64::from(b[1])],
            f64::from(angle),
        );
        let corners: Vec<[f32; 2]> = corners.iter().map(|p| [p[0] as f32, p[1] as f32]).collect();
        canvas.polygon(&corners, BLOCK_COLOUR);
        canvas.circle(self.agent(), AGENT_RADIUS, [50, 90, 220]);
    }
    fn expert(&self) -> Vec<f32> {
        let agent = self.agent();
        let (block, _) = self.world.pose(self.block);
        let to_goal = v2::sub(self.goal, block);
        let u = v2::unit(to_goal);
        // The pushing position: behind the block on the line through the goal.
        let contact = BLOCK_HALF * 1.2 + AGENT_RADIUS;
        let behind = v2::sub(block, v2::scale(u, contact));
        let rel = v2::sub(agent, block);
        let along = v2::dot(rel, u);
        let lateral = v2::cross(u, rel);
        let aligned = along < -contact * 0.8 && lateral.abs() < 0.025;
        if aligned {
            // Push towards the goal, steering back onto the line as the block turns and drifts.
            let target = v2::add(behind, v2::scale(u, v2::norm(to_goal).min(0.06)));
            return steer(agent, target);
        }
        // Go round the block to the pushing position: first sideways out of its way, then back
        // along its side, then in behind it.
        let clearance = BLOCK_HALF * 1.5 + AGENT_RADIUS + 0.02;
        let side = if lateral >= 0.0 { 1.0 } else { -1.0 };
        let sideways = v2::scale(v2::perp(u), side * clearance);
        let waypoint = if along > -contact * 0.8 && lateral.abs() < clearance * 0.9 {
            v2::add(v2::add(block, sideways), v2::scale(u, along))
        } else if along > -contact * 0.8 {
            v2::add(v2::add(block, sideways), v2::scale(u, -contact))
        } else {
            behind
        };
        let waypoint = [waypoint[0].clamp(0.06, 0.94), waypoint[1].clamp(0.06, 0.94)];
        steer(agent, waypoint)
    }
}
