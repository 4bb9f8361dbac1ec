//! `uprise eval` and `uprise report` as a person runs them: exit codes, error messages, and
//! nothing left behind on bad input; a tiny evaluation and its report on success.

use std::path::{Path, PathBuf};
use std::process::{Command, Output};
use std::sync::Arc;

use rand::SeedableRng;
use uprise_learn::mlp::{Activation, Mlp};
use uprise_learn::policy::{Policy, PolicyMeta};
use uprise_robot::{Robot, WheelMode};
use uprise_sim::model::Options;
use uprise_sim::Plane;
use uprise_task::{RecoveryEnv, TaskConfig, World};

fn uprise(args: &[&str]) -> Output {
    Command::new(env!("CARGO_BIN_EXE_uprise"))
        .args(args)
        .output()
        .expect("run uprise")
}

fn scratch(name: &str) -> PathBuf {
    let d = std::env::temp_dir().join(format!("uprise-cli-{name}-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&d);
    std::fs::create_dir_all(&d).unwrap();
    d
}

/// A small random Go2-W policy with short falls and episodes, saved to `path`.
fn tiny_policy(path: &Path) {
    tiny_policy_recording(path, 1);
}

/// The same, its file recording a task with `history` past readings (so a history other than
/// 1 makes a file whose network's input is not its task's observation).
fn tiny_policy_recording(path: &Path, history: usize) {
    let robot = Robot::load("go2w", WheelMode::Active, Options::default()).unwrap();
    let mut task = TaskConfig::default();
    task.episode.drop_s = 0.3;
    task.episode.drop_max_s = 0.3;
    task.episode.episode_s = 0.3;
    let env = RecoveryEnv::new(
        task.clone(),
        Arc::new(robot),
        Arc::new(World::Flat(Plane::flat())),
        1,
        0,
    );
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(4);
    let actor = Mlp::new(
        &[env.num_obs, 8, env.num_actions],
        Activation::Elu,
        0.5,
        &mut rng,
    );
    task.observation.history = history;
    let meta = PolicyMeta {
        robot: "go2w".into(),
        wheels: WheelMode::Active,
        task,
        iteration: 1,
        robot_fingerprint: None,
    };
    Policy::new(actor, Vec::new(), Vec::new(), meta)
        .save(path)
        .unwrap();
}

fn stderr(o: &Output) -> String {
    String::from_utf8_lossy(&o.stderr).to_string()
}

#[test]
fn bad_input_exits_non_zero_with_a_clear_message_and_writes_nothing() {
    let dir = scratch("bad");
    let policy = dir.join("policy.safetensors");
    tiny_policy(&policy);
    let cut = dir.join("cut.safetensors");
    let bytes = std::fs::read(&policy).unwrap();
    std::fs::write(&cut, &bytes[..bytes.len() / 2]).unwrap();
    // The same action count as its robot, another observation size than its task's.
    let odd = dir.join("odd.safetensors");
    tiny_policy_recording(&odd, 2);
    let out = dir.join("results");
    let out_s = out.to_str().unwrap();
    let p = policy.to_str().unwrap();
    let (none, no_run) = (dir.join("none.safetensors"), dir.join("no-run"));
    let cases: Vec<(Vec<&str>, &str)> = vec![
        (vec!["--policy", none.to_str().unwrap()], "none.safetensors"),
        (vec!["--policy", cut.to_str().unwrap()], "cut.safetensors"),
        (
            vec!["--policy", p, "--robot", "go3x"],
            "unknown robot 'go3x'",
        ),
        (
            vec!["--policy", p, "--terrain", "lava"],
            "unknown terrain 'lava'",
        ),
        (vec!["--policy", p, "--wheels", "fixed"], "observations"),
        (
            vec!["--policy", odd.to_str().unwrap()],
            "odd.safetensors: the policy takes 90 observations",
        ),
        (vec!["--run", no_run.to_str().unwrap()], "no-run"),
    ];
    for (args, want) in cases {
        let mut all = vec!["eval", "--episodes", "4", "--out", out_s];
        all.extend(args.iter().copied());
        let o = uprise(&all);
        assert!(!o.status.success(), "{all:?} succeeded");
        let e = stderr(&o);
        assert!(e.contains("error:") && e.contains(want), "{all:?}: {e}");
        assert!(!out.exists(), "{all:?} left {out_s}");
    }
    // `play` likewise makes its folder only when it has an episode to write.
    let gone = dir.join("gone.traj");
    let play_cases: Vec<(Vec<&str>, &str)> = vec![
        (vec!["--policy", none.to_str().unwrap()], "none.safetensors"),
        (vec!["--policy", cut.to_str().unwrap()], "cut.safetensors"),
        (vec!["--policy", p, "--robot", "kyon"], "and gives 16 actions"),
        (
            vec!["--policy", odd.to_str().unwrap()],
            "takes 90 observations and gives 16 actions, but robot 'go2w' with active wheels and this task have 127 and 16",
        ),
        (vec!["--terrain", "lava"], "unknown terrain 'lava'"),
        (vec!["--replay", gone.to_str().unwrap()], "gone.traj"),
    ];
    for (args, want) in play_cases {
        let mut all = vec!["play", "--width", "64", "--height", "64", "--out", out_s];
        all.extend(args.iter().copied());
        let o = uprise(&all);
        let e = stderr(&o);
        assert!(!o.status.success() && e.contains(want), "{all:?}: {e}");
        // Refused before the banner (a note that the robot is another may come first).
        let printed = String::from_utf8_lossy(&o.stdout);
        assert!(
            !printed.contains("uprise play"),
            "{all:?} printed {printed:?}"
        );
        assert!(!out.exists(), "{all:?} left {out_s}");
    }
    // `export` writes no model for a policy whose sizes are not its robot's.
    let onnx = dir.join("odd.onnx");
    let o = uprise(&[
        "export",
        "--policy",
        odd.to_str().unwrap(),
        "--out",
        onnx.to_str().unwrap(),
    ]);
    assert!(
        !o.status.success() && stderr(&o).contains("127 and 16"),
        "{}",
        stderr(&o)
    );
    assert!(!onnx.exists());
    let o = uprise(&["report", dir.join("nope").to_str().unwrap(), "--out", out_s]);
    assert!(!o.status.success());
    assert!(stderr(&o).contains("nope"), "{}", stderr(&o));
    assert!(!out.exists());
    // Only the three policy files: no temporary folders either.
    assert_eq!(std::fs::read_dir(&dir).unwrap().count(), 3);
    std::fs::remove_dir_all(&dir).ok();
}

#[test]
fn a_tiny_evaluation_and_its_report() {
    let dir = scratch("ok");
    let policy = dir.join("policy.safetensors");
    tiny_policy(&policy);
    let results = dir.join("results");
    let o = uprise(&[
        "eval",
        "--policy",
        policy.to_str().unwrap(),
        "--episodes",
        "6",
        "--batch",
        "3",
        "--out",
        results.to_str().unwrap(),
    ]);
    assert!(o.status.success(), "{}", stderr(&o));
    let stdout = String::from_utf8_lossy(&o.stdout);
    assert!(
        stdout.contains("success") && stdout.contains("of 6"),
        "{stdout}"
    );
    assert!(
        stderr(&o).contains("100%"),
        "a progress bar: {}",
        stderr(&o)
    );
    for f in [
        "metrics.json",
        "episodes.csv",
        "traces.safetensors",
        "run.txt",
    ] {
        assert!(results.join(f).exists(), "{f}");
    }
    // The same folder again: refused, the first results untouched.
    let before = std::fs::read(results.join("metrics.json")).unwrap();
    let o = uprise(&[
        "eval",
        "--policy",
        policy.to_str().unwrap(),
        "--episodes",
        "2",
        "--out",
        results.to_str().unwrap(),
    ]);
    assert!(!o.status.success() && stderr(&o).contains("already exists"));
    assert_eq!(std::fs::read(results.join("metrics.json")).unwrap(), before);
    // A policy trained on robot files that have changed since: evaluated, with a note.
    assert!(!stdout.contains("changed since"), "{stdout}");
    let mut p = Policy::load(&policy).unwrap();
    p.meta.robot_fingerprint = Some("0000000000000000".into());
    let older = dir.join("older.safetensors");
    p.save(&older).unwrap();
    let o = uprise(&[
        "eval",
        "--policy",
        older.to_str().unwrap(),
        "--episodes",
        "1",
        "--out",
        dir.join("older").to_str().unwrap(),
    ]);
    let out = String::from_utf8_lossy(&o.stdout);
    assert!(
        o.status.success()
            && out.contains("note: the URDF or settings of robot 'go2w' changed since")
            && out.contains("fingerprint 0000000000000000"),
        "{out}"
    );
    let report = dir.join("report");
    let o = uprise(&[
        "report",
        results.to_str().unwrap(),
        "--out",
        report.to_str().unwrap(),
    ]);
    assert!(o.status.success(), "{}", stderr(&o));
    let md = std::fs::read_to_string(report.join("report.md")).unwrap();
    assert!(md.contains("## 1. Success rate") && md.contains("success.png"));
    std::fs::remove_dir_all(&dir).ok();
}

/// A policy records the settings path it was trained with, which another checkout may lack
/// (a run's copy under `runs/`); `play --robot FILE` takes another settings file of the
/// same robot, and refuses a robot whose observations do not fit the policy.
#[test]
fn play_takes_another_settings_file_for_the_policys_robot() {
    let dir = scratch("play-robot");
    let policy = dir.join("policy.safetensors");
    tiny_policy(&policy);
    let settings = Path::new(env!("CARGO_MANIFEST_DIR")).join("../../assets/robots/go2w.toml");
    let out = dir.join("play");
    let o = uprise(&[
        "play",
        "--policy",
        policy.to_str().unwrap(),
        "--robot",
        settings.to_str().unwrap(),
        "--width",
        "128",
        "--height",
        "96",
        "--out",
        out.to_str().unwrap(),
    ]);
    assert!(o.status.success(), "{}", stderr(&o));
    assert!(out.join("episode-000.traj").exists());
    let wrong = dir.join("play-kyon");
    let o = uprise(&[
        "play",
        "--policy",
        policy.to_str().unwrap(),
        "--robot",
        "kyon",
        "--out",
        wrong.to_str().unwrap(),
    ]);
    let msg = stderr(&o);
    assert!(
        !o.status.success()
            && msg.contains("and gives 16 actions, but robot 'kyon'")
            && msg.contains("policy.safetensors"),
        "{msg}"
    );
    std::fs::remove_dir_all(&dir).ok();
}

/// `uprise --version` names the build's commit, so a bug report can say which code ran.
#[test]
fn version_names_the_commit() {
    let out = uprise(&["--version"]);
    assert!(out.status.success());
    let text = String::from_utf8_lossy(&out.stdout).to_string();
    let (version, commit) = text
        .trim()
        .strip_prefix("uprise ")
        .and_then(|t| t.split_once(" ("))
        .unwrap_or_else(|| panic!("unexpected --version output {text:?}"));
    assert_eq!(version, env!("CARGO_PKG_VERSION"));
    let commit = commit.trim_end_matches(')');
    assert!(
        commit == "unknown"
            || (commit.len() == 12 && commit.chars().all(|c| c.is_ascii_hexdigit())),
        "commit {commit:?}"
    );
}

/// A robot of the user's own, as docs/robots.md walks through it: the example two-wheeled
/// biped (two legs of two joints, not the four legs of the built-in robots) is checked by
/// `uprise robot`, trained, evaluated, watched and exported by path alone.
#[test]
fn your_own_robot_goes_from_settings_file_to_exported_policy() {
    let dir = scratch("own-robot");
    let settings = Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("../../assets/robots/examples/wheeled_biped.toml")
        .canonicalize()
        .unwrap();
    let robot = settings.to_str().unwrap();
    let o = uprise(&["robot", robot, "--stand-s", "0.5"]);
    let text = String::from_utf8_lossy(&o.stdout).to_string();
    assert!(o.status.success(), "{}", stderr(&o));
    assert!(
        text.contains(
            "wheeled_biped: 9.800 kg in 7 bodies, 12 dofs (6 base, 4 leg joints, 2 wheels)"
        ) && text.contains("actor 44 observations, critic 76, 6 actions")
            && text.contains("L_wheel                cylinder r 0.080 l 0.040"),
        "{text}"
    );
    // Its standing height agrees with forward kinematics; a wrong one is pointed out.
    assert!(!text.contains("note: standing_height"), "{text}");
    std::fs::copy(
        settings.with_extension("urdf"),
        dir.join("wheeled_biped.urdf"),
    )
    .unwrap();
    let wrong = dir.join("tall.toml");
    let edited = std::fs::read_to_string(&settings)
        .unwrap()
        .replace("standing_height = 0.410", "standing_height = 0.45");
    std::fs::write(&wrong, edited).unwrap();
    let o = uprise(&["robot", wrong.to_str().unwrap(), "--stand-s", "0.1"]);
    let text = String::from_utf8_lossy(&o.stdout).to_string();
    assert!(o.status.success(), "{}", stderr(&o));
    assert!(
        text.contains("note: standing_height 0.4500 m is 4.0 cm from forward kinematics' 0.4101 m"),
        "{text}"
    );
    let o = uprise(&["robot", dir.join("none.toml").to_str().unwrap()]);
    assert!(
        !o.status.success() && stderr(&o).contains("none.toml: no such robot settings file"),
        "{}",
        stderr(&o)
    );

    let run = dir.join("run");
    let mut train = vec!["train", "--robot", robot, "--iterations", "2", "--out"];
    train.push(run.to_str().unwrap());
    for kv in [
        "envs=4",
        "checkpoint_every=2",
        "eval_every=2",
        "eval_episodes=2",
        "ppo.num_steps=8",
        "ppo.minibatches=2",
        "ppo.actor_hidden=[16]",
        "ppo.critic_hidden=[16]",
        "task.episode.episode_s=0.3",
        "task.episode.drop_s=0.4",
    ] {
        train.extend(["--set", kv]);
    }
    let o = uprise(&train);
    assert!(o.status.success(), "{}", stderr(&o));
    let policy = run.join("policy.safetensors");
    assert!(policy.exists());

    let results = dir.join("results");
    let o = uprise(&[
        "eval",
        "--run",
        run.to_str().unwrap(),
        "--episodes",
        "4",
        "--batch",
        "4",
        "--out",
        results.to_str().unwrap(),
    ]);
    assert!(o.status.success(), "{}", stderr(&o));
    let metrics = std::fs::read_to_string(results.join("metrics.json")).unwrap();
    // Its legs are found as the base's two child limbs; its joints are measured.
    assert!(
        metrics.contains("\"robot\": \"wheeled_biped\"")
            && metrics.contains("\"legs\": [\n    \"L\",\n    \"R\"\n  ]")
            && metrics.contains("L_knee_joint"),
        "{metrics}"
    );

    let play = dir.join("play");
    let o = uprise(&[
        "play",
        "--policy",
        policy.to_str().unwrap(),
        "--width",
        "128",
        "--height",
        "96",
        "--out",
        play.to_str().unwrap(),
    ]);
    assert!(o.status.success(), "{}", stderr(&o));
    assert!(play.join("episode-000.gif").exists());

    let onnx = dir.join("policy.onnx");
    let o = uprise(&[
        "export",
        "--policy",
        policy.to_str().unwrap(),
        "--out",
        onnx.to_str().unwrap(),
    ]);
    assert!(o.status.success(), "{}", stderr(&o));
    let model = std::fs::read(&onnx).unwrap();
    // The joint order travels in the metadata: the biped's, not a built-in robot's.
    let meta = String::from_utf8_lossy(&model);
    assert!(
        meta.contains("L_wheel_joint") && !meta.contains("FL_foot_joint"),
        "the export's metadata does not name the biped's joints"
    );
    std::fs::remove_dir_all(&dir).ok();
}
