//! `reach`: move the pusher onto a target disc. The sanity task: no contact, a one-line expert.
//!
//! World: the unit square. Action: velocity command in [-1, 1]^2 (full speed 0.6 units/s at
//! 10 Hz, so 0.06 per step). Success: pusher centre within 0.05 of the target centre.

use rand::Rng;
use rand_pcg::Pcg64;
use rapier2d::prelude::*;

use super::Task;
use super::physics::World;
use super::render::Canvas;
use super::v2;

const AGENT_RADIUS: f32 = 0.05;
const TARGET_RADIUS: f32 = 0.07;
const SUCCESS_DISTANCE: f32 = 0.05;
pub(crate) const MAX_SPEED: f32 = 0.6;
pub(crate) const SUBSTEPS: u32 = 5;
pub(crate) const FPS: f32 = 10.0;

pub struct Reach {
    world: World,
    agent: RigidBodyHandle,
    target: [f32; 2],
}

/// A kinematic pusher disc: moved by velocity, it shoves dynamic bodies and is never shoved.
pub(crate) fn add_pusher(world: &mut World, radius: f32) -> RigidBodyHandle {
    let agent = world.bodies.insert(
        RigidBodyBuilder::kinematic_velocity_based()
            .translation(Vector::new(0.5, 0.5))
            .can_sleep(false),
    );
    world.colliders.insert_with_parent(
        ColliderBuilder::ball(radius).friction(0.3),
        agent,
        &mut world.bodies,
    );
    agent
}

/// One physics substep: the control step's [`SUBSTEPS`]th part.
pub(crate) const SUBSTEP: f32 = 1.0 / (FPS * SUBSTEPS as f32);

/// Drives the pusher at `v` for [`SUBSTEPS`] substeps, each component cut where the disc of
/// `radius` would cross a wall of the unit square: a kinematic body is not stopped by static
/// walls, and a pusher let through them leaves the arena and the picture (a policy that
/// steered it out could no longer see where it was).
pub(crate) fn drive(
    world: &mut World,
    pusher: RigidBodyHandle,
    radius: f32,
    v: [f32; 2],
    mut substep: impl FnMut(&mut World),
) {
    for _ in 0..SUBSTEPS {
        let at = world.pose(pusher).0;
        let cut = |p: f32, v: f32| ((p + v * SUBSTEP).clamp(radius, 1.0 - radius) - p) / SUBSTEP;
        world.set_velocity(pusher, [cut(at[0], v[0]), cut(at[1], v[1])]);
        substep(world);
    }
}

/// The velocity command of a bounded-speed point controller towards `target`.
pub(crate) fn steer(from: [f32; 2], target: [f32; 2]) -> Vec<f32> {
    let step = MAX_SPEED / FPS;
    let d = v2::scale(v2::sub(target, from), 1.0 / step);
    let n = v2::norm(d);
    let d = if n > 1.0 { v2::scale(d, 1.0 / n) } else { d };
    vec![d[0], d[1]]
}

impl Reach {
    pub fn new() -> Reach {
        let mut world = World::new(SUBSTEP, 0.1);
        world.add_walls(0.0, 1.0, 0.1);
        let agent = add_pusher(&mut world, AGENT_RADIUS);
        Reach {
            world,
            agent,
            target: [0.5, 0.5],
        }
    }

    fn agent(&self) -> [f32; 2] {
        self.world.pose(self.agent).0
    }
}

impl Default for Reach {
    fn default() -> Self {
        Self::new()
    }
}

impl Task for Reach {
    fn extent(&self) -> f32 {
        1.0
    }
    fn fps(&self) -> f32 {
        FPS
    }
    fn reset(&mut self, rng: &mut Pcg64) {
        let agent = [rng.random_range(0.1..0.9), rng.random_range(0.1..0.9)];
        let target = loop {
            let t = [rng.random_range(0.15..0.85), rng.random_range(0.15..0.85)];
            if v2::dist(t, agent) > 0.3 {
                break t;
            }
        };
        self.world.set_pose(self.agent, agent, 0.0);
        self.world.set_velocity(self.agent, [0.0, 0.0]);
        self.target = target;
    }
    fn apply(&mut self, action: &[f32]) {
        let v = [action[0] * MAX_SPEED, action[1] * MAX_SPEED];
        drive(&mut self.world, self.agent, AGENT_RADIUS, v, World::step);
    }
    fn state(&self) -> Vec<f32> {
        let a = self.agent();
        vec![a[0], a[1], self.target[0], self.target[1]]
    }
    fn state_names(&self) -> Vec<&'static str> {
        vec!["agent_x", "agent_y", "target_x", "target_y"]
    }
    fn action_names(&self) -> Vec<&'static str> {
        vec!["vx", "vy"]
    }
    fn action_bounds(&self) -> (Vec<f32>, Vec<f32>) {
        (vec![-1.0, -1.0], vec![1.0, 1.0])
    }
    fn success(&self) -> bool {
        v2::dist(self.agent(), self.target) < SUCCESS_DISTANCE
    }
    fn draw(&self, canvas: &mut Canvas) {
        canvas.clear([235, 235, 228]);
        canvas.circle(self.target, TARGET_RADIUS, [110, 200, 110]);
        canvas.circle(self.agent(), AGENT_RADIUS, [50, 90, 220]);
    }
    fn expert(&self) -> Vec<f32> {
        steer(self.agent(), self.target)
    }
}
