//! `uprise bench train`: samples/s of the whole training loop on the Go2-W task, where the
//! time goes (physics, inference, update), and the update's GFLOP/s against plain matrix
//! products of the same shapes timed in the same run.

use std::sync::Arc;
use std::time::Instant;

use uprise_learn::mlp::{matmul, serial, Mlp, CHUNK_ROWS};
use uprise_learn::ppo::Ppo;
use uprise_robot::Robot;
use uprise_sim::model::Options;
use uprise_sim::Plane;
use uprise_task::{RecoveryEnv, World};

use crate::train::TrainConfig;

/// Floating-point operations of one forward and backward pass of `net` on `batch` rows
/// (forward `2 b i o`, backward twice that per layer, less the first layer's input grad).
fn train_flops(net: &Mlp, batch: usize) -> f64 {
    let mut f = 0.0;
    for l in 0..net.layers() {
        let (i, o) = (net.sizes[l], net.sizes[l + 1]);
        let per = 2.0 * (batch * i * o) as f64;
        f += per * if l == 0 { 2.0 } else { 3.0 };
    }
    f
}

/// The matrix products alone of a forward and backward pass of `net` on `batch` rows,
/// `reps` times, through the same kernel the networks use and, as they do, by blocks of
/// [`CHUNK_ROWS`] rows.
fn products(net: &Mlp, batch: usize, reps: usize) {
    let widest = *net.sizes.iter().max().expect("layers");
    let a = vec![0.5f32; batch * widest];
    let w = vec![0.25f32; widest * widest];
    let mut out = vec![0.0f32; batch * widest];
    let mut gw = vec![0.0f32; widest * widest];
    for _ in 0..reps {
        for r0 in (0..batch).step_by(CHUNK_ROWS) {
            let rows = CHUNK_ROWS.min(batch - r0);
            let (a, out) = (&a[r0 * widest..], &mut out[r0 * widest..]);
            for l in 0..net.layers() {
                let (i, o) = (net.sizes[l], net.sizes[l + 1]);
                let (ii, oo) = (i as isize, o as isize);
                matmul(rows, o, i, out, false, a, (ii, 1), &w, (oo, 1));
            }
            for l in (0..net.layers()).rev() {
                let (i, o) = (net.sizes[l], net.sizes[l + 1]);
                let (ii, oo) = (i as isize, o as isize);
                matmul(i, o, rows, &mut gw, true, a, (1, ii), out, (oo, 1));
                if l > 0 {
                    matmul(rows, i, o, out, false, a, (oo, 1), &w, (1, oo));
                }
            }
        }
    }
}

/// GFLOP/s of both networks' products on `batch` rows: one network after the other, each
/// product split over the thread pool, or (`side_by_side`) the two at once, one per thread,
/// as the update runs them.
fn matmul_rate(actor: &Mlp, critic: &Mlp, batch: usize, reps: usize, side_by_side: bool) -> f64 {
    let t0 = Instant::now();
    if side_by_side {
        rayon::join(
            || serial(|| products(actor, batch, reps)),
            || serial(|| products(critic, batch, reps)),
        );
    } else {
        products(actor, batch, reps);
        products(critic, batch, reps);
    }
    let flops = train_flops(actor, batch) + train_flops(critic, batch);
    flops * reps as f64 / t0.elapsed().as_secs_f64() / 1e9
}

/// Runs the benchmark.
pub fn bench_train(
    robot: &str,
    envs: usize,
    iterations: usize,
) -> Result<(), Box<dyn std::error::Error>> {
    let cfg = TrainConfig {
        robot: robot.into(),
        envs,
        ..TrainConfig::default()
    };
    let robot = Arc::new(Robot::load(&cfg.robot, cfg.wheels, Options::default())?);
    let world = Arc::new(World::Flat(Plane::flat()));
    let threads = rayon::current_num_threads();
    println!(
        "uprise bench train: {} task, {envs} envs x {} steps per iteration, {iterations} timed iterations after one warm-up, {threads} threads",
        robot.name, cfg.ppo.num_steps
    );
    let mut env = RecoveryEnv::new(cfg.task.clone(), robot, world, envs, cfg.seed);
    env.reset();
    let mut ppo = Ppo::for_env(cfg.ppo.clone(), &env, cfg.seed);
    let mut actions = vec![0.0f32; envs * env.num_actions];
    let (mut physics, mut inference, mut update) = (0.0, 0.0, 0.0);
    let t_all = Instant::now();
    for it in 0..=iterations {
        if it == 1 {
            (physics, inference, update) = (0.0, 0.0, 0.0);
        }
        for _ in 0..cfg.ppo.num_steps {
            let t = Instant::now();
            ppo.act(&env.obs, &env.critic_obs, &mut actions);
            inference += t.elapsed().as_secs_f64();
            let t = Instant::now();
            env.step(&actions);
            physics += t.elapsed().as_secs_f64();
            let t = Instant::now();
            ppo.record(&env.rewards, &env.dones);
            inference += t.elapsed().as_secs_f64();
        }
        let t = Instant::now();
        ppo.returns(&env.critic_obs);
        ppo.update();
        update += t.elapsed().as_secs_f64();
        if it == 0 {
            println!(
                "warm-up iteration (includes the fall pool): {:.1} s",
                t_all.elapsed().as_secs_f64()
            );
        }
    }
    let total = physics + inference + update;
    let samples = (iterations * envs * cfg.ppo.num_steps) as f64;
    println!("end to end: {:>8.0} samples/s", samples / total);
    for (name, t) in [
        ("physics (env.step)", physics),
        ("inference (act)", inference),
        ("update", update),
    ] {
        println!(
            "  {name:<20} {:>6.1}% ({:.2} s per iteration)",
            100.0 * t / total,
            t / iterations as f64
        );
    }
    let mb = envs * cfg.ppo.num_steps / cfg.ppo.minibatches;
    let per_mb = train_flops(&ppo.actor, mb) + train_flops(&ppo.critic, mb);
    let steps = (cfg.ppo.epochs * cfg.ppo.minibatches) as f64;
    let achieved = per_mb * steps * iterations as f64 / update / 1e9;
    let reps = 3;
    let split = matmul_rate(&ppo.actor, &ppo.critic, mb, reps, false);
    let side = matmul_rate(&ppo.actor, &ppo.critic, mb, reps, true);
    println!(
        "update: {achieved:.1} GFLOP/s on minibatches of {mb}; the same matrix products alone: {side:.1} GFLOP/s side by side (as the update runs them), {split:.1} split over the threads; ratio {:.2}",
        achieved / side.max(split)
    );
    Ok(())
}
