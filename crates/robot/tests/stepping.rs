//! Whole-robot stepping: limits under flailing, determinism across thread counts.

use std::path::{Path, PathBuf};
use std::sync::Arc;

use glam::{DQuat, DVec3};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use uprise_robot::{load_urdf, LoadOptions};
use uprise_sim::model::{set_free_pose, Actuator};
use uprise_sim::{step, Batch, Data, Model, Plane};

fn robot(name: &str) -> Model {
    let path: PathBuf = Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("../../assets/robots")
        .join(name);
    load_urdf(
        &path,
        &LoadOptions {
            floating: true,
            ..Default::default()
        },
    )
    .unwrap()
}

/// Each leg joint driven at full torque in a random direction, redrawn every 0.2 s, along
/// its motor's torque-speed line (full torque at rest, none at the velocity limit); the
/// wheels (no limits) under velocity control to random speeds within their velocity limit,
/// as their motors would be (at full torque a bare Go2-W wheel would pass 10^4 rad/s).
/// Without the torque-speed line, free-flying legs reached 100-400 rad/s, and KYON's
/// state once diverged at such speeds (fifth session, not traced).
#[test]
// One index runs over the model's dof table, the state and the test's own signs.
#[allow(clippy::needless_range_loop)]
fn joint_limits_hold_under_full_torque_flailing() {
    for name in ["go2w.urdf", "kyon.urdf"] {
        let mut model = robot(name);
        for d in 6..model.nv {
            model.dof_actuator[d] = if model.dof[d].range.is_some() {
                Actuator::Torque
            } else {
                Actuator::Velocity { kd: 0.5 }
            };
        }
        let mut data = Data::new(&model);
        set_free_pose(
            &mut data.qpos,
            DVec3::new(0.0, 0.0, 0.8),
            DQuat::from_rotation_x(2.0),
        );
        // Start inside the limits (the zero pose is outside some knee ranges).
        for d in 6..model.nv {
            if let Some((lo, hi)) = model.dof[d].range {
                data.qpos[model.dof_qposadr(d)] = 0.0f64.clamp(lo, hi);
            }
        }
        let mut rng = ChaCha8Rng::seed_from_u64(7);
        let ground = Plane::flat();
        let mut worst: f64 = 0.0;
        let steps = (10.0 / model.opt.dt) as usize;
        let mut sign = vec![0.0; model.nv];
        for k in 0..steps {
            for d in 6..model.nv {
                let p = model.dof[d];
                match model.dof_actuator[d] {
                    Actuator::Torque => {
                        if k % 40 == 0 {
                            sign[d] = if rng.random::<bool>() { 1.0 } else { -1.0 };
                        }
                        // A motor's torque falls linearly to zero at its velocity limit
                        // when turning the way it pushes (its torque-speed line).
                        let along = (sign[d] * data.qvel[d]).max(0.0);
                        data.ctrl[d] = sign[d] * p.effort * (1.0 - along / p.velocity).max(0.0);
                    }
                    _ if k % 40 == 0 => {
                        data.ctrl[d] = rng.random_range(-p.velocity..p.velocity);
                    }
                    _ => {}
                }
            }
            step(&model, &mut data, &ground);
            assert!(data.is_finite(), "{name}: non-finite state at step {k}");
            for d in 6..model.nv {
                if let Some((lo, hi)) = model.dof[d].range {
                    let q = data.qpos[model.dof_qposadr(d)];
                    let viol = (lo - q).max(q - hi);
                    worst = worst.max(viol);
                }
            }
        }
        eprintln!("{name}: worst limit violation {worst:.4} rad over 10 s of flailing");
        assert!(worst <= 0.05, "{name}: limit violated by {worst} rad");
    }
}

fn flail_batch(threads: usize) -> Vec<Data> {
    let model = Arc::new({
        let mut m = robot("go2w.urdf");
        for d in 6..m.nv {
            m.dof_actuator[d] = if m.dof[d].range.is_some() {
                Actuator::Position { kp: 25.0, kd: 0.5 }
            } else {
                Actuator::Velocity { kd: 0.5 }
            };
        }
        m
    });
    let mut batch = Batch::new(model.clone(), 64);
    let mut rng = ChaCha8Rng::seed_from_u64(3);
    for d in batch.envs.iter_mut() {
        let axis = DVec3::new(rng.random(), rng.random(), rng.random()) - 0.5;
        set_free_pose(
            &mut d.qpos,
            DVec3::new(0.0, 0.0, 0.6),
            DQuat::from_axis_angle(axis.normalize(), rng.random::<f64>() * 3.0),
        );
    }
    let pool = rayon::ThreadPoolBuilder::new()
        .num_threads(threads)
        .build()
        .unwrap();
    let ground = Plane::flat();
    pool.install(|| {
        for k in 0..1000 {
            if k % 40 == 0 {
                for env in batch.envs.iter_mut() {
                    for d in 6..model.nv {
                        env.ctrl[d] = match model.dof[d].range {
                            Some((lo, hi)) => rng.random_range(lo..hi),
                            None => rng.random_range(-10.0..10.0),
                        };
                    }
                }
            }
            batch.step(&ground, 1);
        }
    });
    batch.envs
}

#[test]
fn batch_is_bitwise_deterministic_across_thread_counts() {
    let one = flail_batch(1);
    let two = flail_batch(2);
    let mut moved = 0.0f64;
    for (a, b) in one.iter().zip(&two) {
        assert!(a.is_finite());
        for (x, y) in a.qpos.iter().zip(&b.qpos).chain(a.qvel.iter().zip(&b.qvel)) {
            assert_eq!(
                x.to_bits(),
                y.to_bits(),
                "states differ between 1 and 2 threads"
            );
        }
        moved = moved.max(a.qvel.iter().map(|v| v.abs()).fold(0.0, f64::max));
    }
    assert!(moved > 0.1, "nothing moved");
}

/// Two constraint rows' Delassus entry is a dot product up to `dof_meet` of their leaf
/// dofs: that must reach every dof the two paths share. On Go2-W, dofs of two legs meet at
/// the free base's six, and a leg's dofs at the shallower one.
#[test]
fn dof_paths_meet_at_their_deepest_shared_dof() {
    let m = robot("go2w.urdf");
    let nv = m.nv;
    // A leg dof's leg: the first dof after the base on its path from the root.
    let leg = |d: usize| (d >= 6).then(|| m.dof_path(d)[m.dof_path(d).len() - 7]);
    for a in 0..nv {
        for b in 0..nv {
            let shared: Vec<usize> = m
                .dof_path(a)
                .iter()
                .copied()
                .filter(|k| m.dof_path(b).contains(k))
                .collect();
            let meet = m.dof_meet[a * nv + b];
            assert_eq!(
                meet,
                shared.iter().max().map_or(0, |k| k + 1),
                "dofs {a} and {b}"
            );
            if let (Some(la), Some(lb)) = (leg(a), leg(b)) {
                if la != lb {
                    assert_eq!(meet, 6, "dofs {a} and {b} (legs {la} and {lb})");
                } else if m.dof_path(a.max(b)).contains(&a.min(b)) {
                    assert_eq!(meet, a.min(b) + 1, "dofs {a} and {b} (one leg)");
                }
            }
        }
    }
}
