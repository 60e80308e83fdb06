//! `pusht`: a re-implementation of PushT as used by Diffusion Policy and LeRobot (gym-pusht).
//!
//! Faithful to the pymunk original in: the 512 x 512 world with walls at 5 and 506; a circle
//! agent of radius 15 driven by PD control (k_p 100, k_v 20) towards the commanded target
//! point, 10 physics steps of 0.01 s per 10 Hz control step; the T block (bar 120 x 30, stem
//! 30 x 90, mass 1, centre of gravity at the mean of the two rectangles' centroids, moment 3000
//! as pymunk's code computes it); a fixed goal pose (256, 256, pi/4); quasi-static motion
//! (pymunk damping 0); zero contact friction (the original sets `friction` on bodies, where
//! pymunk ignores it); reward clip(coverage / 0.95, 0, 1) and success when coverage > 0.95,
//! with coverage computed from exact polygon intersection; start state drawn as in gym-pusht
//! (agent in [50, 450)^2, block in [100, 400)^2 on integers, angle ~ N(0,1) * 2pi - pi).
//!
//! Differs in: rapier2d instead of Chipmunk (contact resolution differs in detail, so
//! trajectories are not bit-identical to pymunk's); our own random generator (seeds do not
//! reproduce gym-pusht's start states); frames are rasterised directly at the observation size
//! with anti-aliasing instead of drawn at 512 and resized with OpenCV; walls are boxes rather
//! than 2-unit-radius segments.

use rand::Rng;
use rand_distr::{Distribution, StandardNormal};
use rand_pcg::Pcg64;
use rapier2d::prelude::*;

use super::Task;
use super::geometry::{self, Point};
use super::physics::World;
use super::render::Canvas;
use super::v2;

const AGENT_RADIUS: f32 = 15.0;
const K_P: f32 = 100.0;
const K_V: f32 = 20.0;
const DT: f32 = 0.01;
const SUBSTEPS: u32 = 10;
const FPS: f32 = 10.0;
pub const GOAL_POSE: [f64; 3] = [256.0, 256.0, std::f64::consts::FRAC_PI_4];
pub const SUCCESS_COVERAGE: f64 = 0.95;
/// Centre of gravity in the block's frame: mean of the bar (0, 15) and stem (0, 75) centroids.
const COG: [f32; 2] = [0.0, 45.0];

/// The T as two disjoint rectangles in the block's frame (bar, then stem).
pub fn tee_parts() -> [Vec<Point>; 2] {
    [
        vec![[-60.0, 0.0], [60.0, 0.0], [60.0, 30.0], [-60.0, 30.0]],
        vec![[-15.0, 30.0], [15.0, 30.0], [15.0, 120.0], [-15.0, 120.0]],
    ]
}

/// Fraction of the goal T covered by a T at `pose` (x, y, angle of the block's frame).
pub fn coverage(pose: [f64; 3]) -> f64 {
    let place = |p: [f64; 3]| -> Vec<Vec<Point>> {
        tee_parts()
            .iter()
            .map(|part| geometry::transform(part, [p[0], p[1]], p[2]))
            .collect()
    };
    let goal = place(GOAL_POSE);
    let goal_area: f64 = goal.iter().map(|g| geometry::area(g)).sum();
    geometry::intersection_area(&place(pose), &goal) / goal_area
}

pub struct PushT {
    world: World,
    agent: RigidBodyHandle,
    block: RigidBodyHandle,
    /// The expert's current push, kept for a few steps so it does not dither between two.
    plan: std::cell::RefCell<Option<Plan>>,
}

/// A push the expert chose: once the agent has reached `from` (world), towards `target`
/// (world) for [`PUSH_STEPS`] control steps, then back to `from` for [`RETREAT_STEPS`].
#[derive(Clone, Copy)]
struct Plan {
    from: [f32; 2],
    target: [f32; 2],
    pushing_steps: u32,
    moving_steps: u32,
    /// Which way the agent goes round the block to `from` (+1 anticlockwise), chosen the
    /// first time the straight way is blocked and kept, so it does not dither.
    orbit: Option<f32>,
}

/// Control steps one push lasts (the PD-driven agent covers about 80% of the way to a held
/// target in three).
const PUSH_STEPS: u32 = 3;
/// Control steps after a push in which the agent backs off to where the push started: leaving
/// the block sideways while pressed against it would drag it.
const RETREAT_STEPS: u32 = 2;
/// How near the push's start the agent must be to begin it.
const ARRIVED: f32 = 4.0;
/// Candidate pushes simulated whole (walk, push, back-off from the current state) after the
/// quick ranking from rest.
const FINALISTS: usize = 12;
/// The T's radius of gyration about its centre of gravity (moment 3000, mass 1): the pose
/// cost weighs a radian of turn as this many units of travel.
const GYRATION: f64 = 54.8;

/// Where the centre of gravity of a T at `pose` (x, y, angle of the block's frame) lies.
fn centre_of_gravity(pose: [f64; 3]) -> [f64; 2] {
    let (s, c) = pose[2].sin_cos();
    let g = [f64::from(COG[0]), f64::from(COG[1])];
    [c * g[0] - s * g[1] + pose[0], s * g[0] + c * g[1] + pose[1]]
}

/// The block's pose error as the expert weighs it: the distance of its centre of gravity to
/// the goal's plus its turn to the goal's angle, in length units.
pub fn pose_cost(pose: [f64; 3]) -> f64 {
    let (a, b) = (centre_of_gravity(pose), centre_of_gravity(GOAL_POSE));
    let turn = (pose[2] - GOAL_POSE[2] + std::f64::consts::PI).rem_euclid(std::f64::consts::TAU)
        - std::f64::consts::PI;
    (a[0] - b[0]).hypot(a[1] - b[1]) + GYRATION * turn.abs()
}

/// The block's pose in a state vector (`state_names` order: agent x, y, block x, y, angle);
/// `None` for a vector of another length.
pub fn block_pose_of(state: &[f32]) -> Option<[f64; 3]> {
    match state {
        [_, _, bx, by, angle] => Some([f64::from(*bx), f64::from(*by), f64::from(*angle)]),
        _ => None,
    }
}

/// A potential for dense progress rewards from a state vector, in table widths (as push's,
/// whose table is 1 wide): minus the block's [`pose_cost`] and half the agent's distance to
/// the block's centre of gravity, over the 512-unit world.
pub fn progress_of(state: &[f32]) -> Option<f32> {
    let pose = block_pose_of(state)?;
    let cog = centre_of_gravity(pose);
    let agent = (f64::from(state[0]) - cog[0]).hypot(f64::from(state[1]) - cog[1]);
    Some((-(pose_cost(pose) + 0.5 * agent) / 512.0) as f32)
}

/// Whether a state vector is solved by PushT's rule, coverage above `1 - fraction * (1 -`
/// [`SUCCESS_COVERAGE`]`)`: at `fraction` 1 the task's own 0.95, below 1 stricter.
pub fn solved_within(state: &[f32], fraction: f32) -> Option<bool> {
    let pose = block_pose_of(state)?;
    Some(coverage(pose) > 1.0 - f64::from(fraction) * (1.0 - SUCCESS_COVERAGE))
}

impl PushT {
    pub fn new() -> PushT {
        let mut world = World::new(DT, 30.0);
        world.add_walls(5.0, 506.0, 20.0);
        let agent = world.bodies.insert(
            RigidBodyBuilder::kinematic_velocity_based()
                .translation(Vector::new(256.0, 400.0))
                .can_sleep(false),
        );
        world.colliders.insert_with_parent(
            ColliderBuilder::ball(AGENT_RADIUS).friction(0.0),
            agent,
            &mut world.bodies,
        );
        let block = world.bodies.insert(
            RigidBodyBuilder::dynamic()
                .translation(Vector::new(256.0, 300.0))
                .can_sleep(false)
                .additional_mass_properties(MassProperties::new(
                    Vector::new(COG[0], COG[1]),
                    1.0,
                    3000.0,
                )),
        );
        for part in tee_parts() {
            let points: Vec<Vector> = part
                .iter()
                .map(|p| Vector::new(p[0] as f32, p[1] as f32))
                .collect();
            if let Some(collider) = ColliderBuilder::convex_polyline(points) {
                world.colliders.insert_with_parent(
                    collider.density(0.0).friction(0.0),
                    block,
                    &mut world.bodies,
                );
            }
        }
        PushT {
            world,
            agent,
            block,
            plan: std::cell::RefCell::new(None),
        }
    }

    fn agent(&self) -> [f32; 2] {
        self.world.pose(self.agent).0
    }

    fn block_pose(&self) -> [f64; 3] {
        let (p, a) = self.world.pose(self.block);
        [f64::from(p[0]), f64::from(p[1]), f64::from(a)]
    }

    pub fn coverage(&self) -> f64 {
        coverage(self.block_pose())
    }

    /// Whether `point` (world) is within `margin` of the block.
    fn near_block(&self, point: [f32; 2], margin: f32) -> bool {
        let (p, a) = self.world.pose(self.block);
        let rel = v2::sub(point, p);
        let (s, c) = a.sin_cos();
        let local = [c * rel[0] + s * rel[1], -s * rel[0] + c * rel[1]];
        let inside = |x0: f32, x1: f32, y0: f32, y1: f32| {
            local[0] > x0 - margin
                && local[0] < x1 + margin
                && local[1] > y0 - margin
                && local[1] < y1 + margin
        };
        inside(-60.0, 60.0, 0.0, 30.0) || inside(-15.0, 15.0, 30.0, 120.0)
    }
}

impl Default for PushT {
    fn default() -> Self {
        Self::new()
    }
}

impl Task for PushT {
    fn extent(&self) -> f32 {
        512.0
    }
    fn fps(&self) -> f32 {
        FPS
    }
    fn reset(&mut self, rng: &mut Pcg64) {
        let agent = [
            rng.random_range(50..450) as f32,
            rng.random_range(50..450) as f32,
        ];
        let block = [
            rng.random_range(100..400) as f32,
            rng.random_range(100..400) as f32,
        ];
        let normal: f32 = StandardNormal.sample(rng);
        let angle = normal * std::f32::consts::TAU - std::f32::consts::PI;
        self.world.set_pose(self.agent, agent, 0.0);
        self.world.set_velocity(self.agent, [0.0, 0.0]);
        self.world.set_pose(self.block, block, angle);
        self.world.halt(self.block);
        self.plan.replace(None);
        // As in the original, one physics step lets the placement take effect.
        self.world.step();
        self.world.halt(self.block);
    }
    fn apply(&mut self, action: &[f32]) {
        let target = [action[0], action[1]];
        for _ in 0..SUBSTEPS {
            let pos = self.agent();
            let vel = self.world.velocity(self.agent);
            let acc = v2::add(v2::scale(v2::sub(target, pos), K_P), v2::scale(vel, -K_V));
            self.world
                .set_velocity(self.agent, v2::add(vel, v2::scale(acc, DT)));
            self.world.halt(self.block);
            self.world.step();
        }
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
            angle.rem_euclid(std::f32::consts::TAU),
        ]
    }
    fn state_names(&self) -> Vec<&'static str> {
        vec!["agent_x", "agent_y", "block_x", "block_y", "block_angle"]
    }
    fn action_names(&self) -> Vec<&'static str> {
        vec!["target_x", "target_y"]
    }
    fn action_bounds(&self) -> (Vec<f32>, Vec<f32>) {
        (vec![0.0, 0.0], vec![512.0, 512.0])
    }
    fn success(&self) -> bool {
        self.coverage() > SUCCESS_COVERAGE
    }
    fn reward(&self) -> f32 {
        self.outcome().0
    }
    /// Both from one coverage computation (two polygon intersections).
    fn outcome(&self) -> (f32, bool) {
        let coverage = self.coverage();
        (
            (coverage / SUCCESS_COVERAGE).clamp(0.0, 1.0) as f32,
            coverage > SUCCESS_COVERAGE,
        )
    }
    fn draw(&self, canvas: &mut Canvas) {
        canvas.clear([255, 255, 255]);
        let to_f32 = |poly: Vec<Point>| -> Vec<[f32; 2]> {
            poly.iter().map(|p| [p[0] as f32, p[1] as f32]).collect()
        };
        let goal = GOAL_POSE;
        for part in tee_parts() {
            canvas.polygon(
                &to_f32(geometry::transform(&part, [goal[0], goal[1]], goal[2])),
                [144, 238, 144],
            );
        }
        let b = self.block_pose();
        for part in tee_parts() {
            canvas.polygon(
                &to_f32(geometry::transform(&part, [b[0], b[1]], b[2])),
                [119, 136, 153],
            );
        }
        canvas.circle(self.agent(), AGENT_RADIUS, [65, 105, 225]);
    }

    /// A push planner that tries its pushes in a copy of the world first. When it has no
    /// push under way it simulates candidate pushes (from just outside the T's outline, at
    /// five points of each of its eight edges, along the edge's inward normal and 0.4 rad to
    /// either side, 3, 10 or 30 units deep, each for [`PUSH_STEPS`] steps) and keeps the one
    /// that leaves the block's pose nearest the goal ([`pose_cost`], plus a little for the
    /// way to its start); it then walks the agent around the block to the push's start and
    /// pushes. Deterministic: the copy starts from the same state each time.
    fn expert(&self) -> Vec<f32> {
        let agent = self.agent();
        let mut plan = self.plan.borrow_mut();
        let mut target = plan.as_mut().and_then(|p| self.follow(p));
        if target.is_none() {
            *plan = self.best_push(agent);
            target = plan.as_mut().and_then(|p| self.follow(p));
        }
        let target = target.unwrap_or(agent);
        vec![target[0].clamp(0.0, 512.0), target[1].clamp(0.0, 512.0)]
    }
}

impl PushT {
    /// This step's commanded point under `plan` (walk to its start, push, back off), `None`
    /// once it is over (or its walk took too long).
    fn follow(&self, plan: &mut Plan) -> Option<[f32; 2]> {
        if plan.pushing_steps >= PUSH_STEPS + RETREAT_STEPS || plan.moving_steps >= 40 {
            return None;
        }
        let agent = self.agent();
        Some(
            if plan.pushing_steps > 0 || v2::dist(agent, plan.from) < ARRIVED {
                plan.pushing_steps += 1;
                if plan.pushing_steps > PUSH_STEPS {
                    plan.from
                } else {
                    plan.target
                }
            } else {
                plan.moving_steps += 1;
                self.approach(agent, plan.from, &mut plan.orbit)
            },
        )
    }

    /// The simulated best push from the current state, `None` if no candidate can start.
    fn best_push(&self, agent: [f32; 2]) -> Option<Plan> {
        let (pos, angle) = self.world.pose(self.block);
        let (s, c) = angle.sin_cos();
        let to_world = |p: [f32; 2]| [c * p[0] - s * p[1] + pos[0], s * p[0] + c * p[1] + pos[1]];
        let rotate = |v: [f32; 2]| [c * v[0] - s * v[1], s * v[0] + c * v[1]];
        // Outline edges of the T (block frame) with outward normals.
        let edges: [([f32; 2], [f32; 2], [f32; 2]); 8] = [
            ([-60.0, 0.0], [60.0, 0.0], [0.0, -1.0]),
            ([60.0, 0.0], [60.0, 30.0], [1.0, 0.0]),
            ([60.0, 30.0], [15.0, 30.0], [0.0, 1.0]),
            ([15.0, 30.0], [15.0, 120.0], [1.0, 0.0]),
            ([15.0, 120.0], [-15.0, 120.0], [0.0, 1.0]),
            ([-15.0, 120.0], [-15.0, 30.0], [-1.0, 0.0]),
            ([-15.0, 30.0], [-60.0, 30.0], [0.0, 1.0]),
            ([-60.0, 30.0], [-60.0, 0.0], [-1.0, 0.0]),
        ];
        let mut scratch = PushT::new();
        let mut ranked: Vec<(f64, Plan)> = Vec::new();
        for (a, e, n) in edges {
            for t in [0.1, 0.3, 0.5, 0.7, 0.9] {
                let q = to_world([a[0] + (e[0] - a[0]) * t, a[1] + (e[1] - a[1]) * t]);
                let inward = rotate([-n[0], -n[1]]);
                for off in [0.0f32, 0.4, -0.4] {
                    let (so, co) = off.sin_cos();
                    let dir = [
                        co * inward[0] - so * inward[1],
                        so * inward[0] + co * inward[1],
                    ];
                    let from = v2::sub(q, v2::scale(dir, AGENT_RADIUS + 1.0));
                    let inside = (5.0 + AGENT_RADIUS..506.0 - AGENT_RADIUS).contains(&from[0])
                        && (5.0 + AGENT_RADIUS..506.0 - AGENT_RADIUS).contains(&from[1]);
                    if !inside || self.near_block(from, AGENT_RADIUS - 1.0) {
                        continue;
                    }
                    for depth in [1.5, 4.0, 10.0, 30.0] {
                        let target = v2::add(q, v2::scale(dir, depth));
                        let after = scratch.pushed((pos, angle), from, target);
                        let cost = pose_cost(after) + 0.01 * f64::from(v2::dist(agent, from));
                        let plan = Plan {
                            from,
                            target,
                            pushing_steps: 0,
                            moving_steps: 0,
                            orbit: None,
                        };
                        ranked.push((cost, plan));
                    }
                }
            }
        }
        ranked.sort_by(|a, b| a.0.total_cmp(&b.0));
        ranked.truncate(FINALISTS);
        // The finalists as they would go from here: the walk to a push's start can nudge the
        // block, and the agent arrives with some speed and a few units off.
        ranked
            .into_iter()
            .map(|(_, plan)| (self.played(plan), plan))
            .min_by(|a, b| a.0.total_cmp(&b.0))
            .map(|(_, plan)| plan)
    }

    /// What `plan` is worth run to its end in a copy of this world: the pose cost it leaves
    /// less 20 per unit of coverage, plus 0.1 per step it takes; a success on the way is
    /// worth more than any pose (and sooner more than later).
    fn played(&self, mut plan: Plan) -> f64 {
        let mut copy = PushT {
            world: self.world.clone(),
            agent: self.agent,
            block: self.block,
            plan: std::cell::RefCell::new(None),
        };
        let mut steps = 0.0;
        while let Some(target) = copy.follow(&mut plan) {
            copy.apply(&target);
            steps += 1.0;
            if copy.success() {
                return -1000.0 + steps;
            }
        }
        let pose = copy.block_pose();
        pose_cost(pose) - 20.0 * coverage(pose) + 0.1 * steps
    }

    /// The block's pose after the agent, at rest at `from`, pushes towards `target` for
    /// [`PUSH_STEPS`] steps with the block at `block` and backs off to `from` again.
    fn pushed(&mut self, block: ([f32; 2], f32), from: [f32; 2], target: [f32; 2]) -> [f64; 3] {
        self.world.set_pose(self.agent, from, 0.0);
        self.world.set_velocity(self.agent, [0.0, 0.0]);
        self.world.set_pose(self.block, block.0, block.1);
        self.world.halt(self.block);
        for _ in 0..PUSH_STEPS {
            self.apply(&target);
        }
        for _ in 0..RETREAT_STEPS {
            self.apply(&from);
        }
        self.block_pose()
    }

    /// Where to send the agent this step on its way to `to` without touching the block:
    /// around the block's centre of gravity while the straight way is blocked, else straight
    /// to the point (PD control is critically damped: it covers 96% of the way in five steps
    /// without overshooting).
    fn approach(&self, agent: [f32; 2], to: [f32; 2], orbit: &mut Option<f32>) -> [f32; 2] {
        let (pos, angle) = self.world.pose(self.block);
        let (s, c) = angle.sin_cos();
        let cog = [
            c * COG[0] - s * COG[1] + pos[0],
            s * COG[0] + c * COG[1] + pos[1],
        ];
        // The last stretch ends next to the outline: only the way there must keep clear.
        let clear = v2::dist(agent, to).max(1.0);
        let blocked = (1..=10).any(|k| {
            let along = (k as f32 / 10.0) * (clear - 8.0).max(0.0) / clear;
            let p = v2::add(agent, v2::scale(v2::sub(to, agent), along));
            self.near_block(p, AGENT_RADIUS + 2.0)
        });
        if blocked {
            // Orbit the centre of gravity towards the approach point.
            let from = v2::sub(agent, cog);
            let towards = v2::sub(to, cog);
            let sign = *orbit.get_or_insert(if v2::cross(from, towards) >= 0.0 {
                1.0
            } else {
                -1.0
            });
            let step = 0.7 * sign;
            let (ss, cs) = step.sin_cos();
            let u = v2::unit(from);
            let rotated = [cs * u[0] - ss * u[1], ss * u[0] + cs * u[1]];
            v2::add(cog, v2::scale(rotated, 115.0))
        } else {
            to
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn coverage_of_hand_computed_poses() {
        // Exactly on the goal.
        assert!((coverage(GOAL_POSE) - 1.0).abs() < 1e-9);
        // Shifted by half the bar's width (60) along the goal's own x axis: the bar overlaps
        // by 60 of 120 (1800 of 3600), the stem (30 wide, at |x| < 15) not at all.
        let (s, c) = GOAL_POSE[2].sin_cos();
        let shifted = [
            GOAL_POSE[0] + 60.0 * c,
            GOAL_POSE[1] + 60.0 * s,
            GOAL_POSE[2],
        ];
        assert!((coverage(shifted) - 1800.0 / 6300.0).abs() < 1e-9);
        // Shifted by half the stem's width (15): bar 105/120 of 3600, stem 15/30 of 2700.
        let shifted = [
            GOAL_POSE[0] + 15.0 * c,
            GOAL_POSE[1] + 15.0 * s,
            GOAL_POSE[2],
        ];
        assert!((coverage(shifted) - (3150.0 + 1350.0) / 6300.0).abs() < 1e-9);
        // Far away: nothing.
        assert_eq!(coverage([50.0, 50.0, 0.0]), 0.0);
        // Turned by pi about the goal origin: the bars overlap only at y in [0,30] vs [-30,0].
        assert!(
            coverage([
                GOAL_POSE[0],
                GOAL_POSE[1],
                GOAL_POSE[2] + std::f64::consts::PI
            ]) < 1e-9
        );
    }
}
