//! A thin owner of rapier2d's world state, with the few operations the tasks need. No gravity:
//! every task is a top-down view of a table.

use rapier2d::prelude::*;

pub struct World {
    pub bodies: RigidBodySet,
    pub colliders: ColliderSet,
    impulse_joints: ImpulseJointSet,
    multibody_joints: MultibodyJointSet,
    soft_bodies: SoftBodySet,
    pipeline: PhysicsPipeline,
    broad_phase: BroadPhaseBvh,
    narrow_phase: NarrowPhase,
    islands: IslandManager,
    ccd: CCDSolver,
    pub params: IntegrationParameters,
}

impl Clone for World {
    /// The same state; the pipeline (scratch buffers only) starts afresh.
    fn clone(&self) -> World {
        World {
            bodies: self.bodies.clone(),
            colliders: self.colliders.clone(),
            impulse_joints: self.impulse_joints.clone(),
            multibody_joints: self.multibody_joints.clone(),
            soft_bodies: self.soft_bodies.clone(),
            pipeline: PhysicsPipeline::new(),
            broad_phase: self.broad_phase.clone(),
            narrow_phase: self.narrow_phase.clone(),
            islands: self.islands.clone(),
            ccd: self.ccd.clone(),
            params: self.params,
        }
    }
}

impl World {
    /// An empty world stepping `dt` seconds at a time; `length_unit` is the typical object size
    /// in world units (rapier scales its tolerances by it).
    pub fn new(dt: f32, length_unit: f32) -> World {
        let params = IntegrationParameters {
            dt,
            length_unit,
            ..IntegrationParameters::default()
        };
        World {
            bodies: RigidBodySet::new(),
            colliders: ColliderSet::new(),
            impulse_joints: ImpulseJointSet::new(),
            multibody_joints: MultibodyJointSet::new(),
            soft_bodies: SoftBodySet::new(),
            pipeline: PhysicsPipeline::new(),
            broad_phase: BroadPhaseBvh::new(),
            narrow_phase: NarrowPhase::new(),
            islands: IslandManager::new(),
            ccd: CCDSolver::new(),
            params,
        }
    }

    pub fn step(&mut self) {
        self.pipeline.step(
            Vector::ZERO,
            &self.params,
            &mut self.islands,
            &mut self.broad_phase,
            &mut self.narrow_phase,
            &mut self.bodies,
            &mut self.colliders,
            &mut self.impulse_joints,
            &mut self.multibody_joints,
            &mut self.soft_bodies,
            &mut self.ccd,
            &(),
            &(),
        );
    }

    /// Four static walls whose inner faces bound `lo..hi` in x and y.
    pub fn add_walls(&mut self, lo: f32, hi: f32, thickness: f32) {
        let mid = (lo + hi) / 2.0;
        let half = (hi - lo) / 2.0 + thickness;
        let walls = [
            (
                Vector::new(mid, lo - thickness / 2.0),
                half,
                thickness / 2.0,
            ),
            (
                Vector::new(mid, hi + thickness / 2.0),
                half,
                thickness / 2.0,
            ),
            (
                Vector::new(lo - thickness / 2.0, mid),
                thickness / 2.0,
                half,
            ),
            (
                Vector::new(hi + thickness / 2.0, mid),
                thickness / 2.0,
                half,
            ),
        ];
        for (centre, hx, hy) in walls {
            self.colliders.insert(
                ColliderBuilder::cuboid(hx, hy)
                    .translation(centre)
                    .friction(0.0),
            );
        }
    }

    pub fn pose(&self, body: RigidBodyHandle) -> ([f32; 2], f32) {
        let b = &self.bodies[body];
        let t = b.translation();
        ([t.x, t.y], b.rotation().angle())
    }

    pub fn set_pose(&mut self, body: RigidBodyHandle, position: [f32; 2], angle: f32) {
        let b = &mut self.bodies[body];
        b.set_translation(Vector::new(position[0], position[1]), true);
        b.set_rotation(Rotation::new(angle), true);
    }

    pub fn velocity(&self, body: RigidBodyHandle) -> [f32; 2] {
        let v = self.bodies[body].linvel();
        [v.x, v.y]
    }

    pub fn set_velocity(&mut self, body: RigidBodyHandle, v: [f32; 2]) {
        self.bodies[body].set_linvel(Vector::new(v[0], v[1]), true);
    }

    /// Stops a body dead: the quasi-static pushing of a table top, where a block moves only
    /// while something pushes it (PushT's pymunk space uses damping 0 for the same effect).
    pub fn halt(&mut self, body: RigidBodyHandle) {
        let b = &mut self.bodies[body];
        b.set_linvel(Vector::ZERO, true);
        b.set_angvel(0.0, true);
    }
}
