//! Forward dynamics against MuJoCo's `mj_forward` on the same URDF files (contacts, limits
//! and friction off). The fixtures are written by `tools/gen_fd_fixture.py`; regenerate them
//! with `tools/regen_fixtures.sh`.

use std::path::{Path, PathBuf};

use glam::DVec3;
use serde_json::Value;
use uprise_robot::{load_urdf, LoadOptions};
use uprise_sim::kinematics::{fwd_position, fwd_velocity};
use uprise_sim::{aba, crba, rnea, Data, Model};

fn repo() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("../..")
}

fn floats(v: &Value) -> Vec<f64> {
    v.as_array()
        .unwrap()
        .iter()
        .map(|x| x.as_f64().unwrap())
        .collect()
}

/// Our dof index for each MuJoCo dof (free joint first when floating).
fn dof_map(model: &Model, fixture: &Value) -> Vec<usize> {
    let mut map = Vec::new();
    if model.floating() {
        map.extend(0..6);
    }
    for name in fixture["dof_joint_names"].as_array().unwrap() {
        let name = name.as_str().unwrap();
        map.push(
            model
                .joint_dof(name)
                .unwrap_or_else(|| panic!("joint {name} missing")),
        );
    }
    assert_eq!(map.len(), model.nv, "dof count differs from MuJoCo's");
    map
}

/// Sets our state from a MuJoCo state (the free joint's conventions are the same).
fn set_state(model: &Model, data: &mut Data, map: &[usize], s: &Value) {
    let qpos = floats(&s["qpos"]);
    let qvel = floats(&s["qvel"]);
    let off = if model.floating() { 6 } else { 0 };
    let qoff = if model.floating() { 7 } else { 0 };
    if model.floating() {
        data.qpos[..7].copy_from_slice(&qpos[..7]);
        data.qvel[..6].copy_from_slice(&qvel[..6]);
    }
    for (k, &d) in map.iter().enumerate().skip(off) {
        data.qvel[d] = qvel[k];
        data.qpos[model.dof_qposadr(d)] = qpos[qoff + (k - off)];
    }
}

/// Our accelerations in MuJoCo's dof order.
fn to_mujoco_order(map: &[usize], qacc: &[f64]) -> Vec<f64> {
    map.iter().map(|&d| qacc[d]).collect()
}

/// A fixture and our model of the URDF it was made from.
fn load_fixture(name: &str) -> (Value, Model) {
    let path = repo().join("tests/fixtures").join(name);
    let fixture: Value = serde_json::from_str(&std::fs::read_to_string(&path).unwrap()).unwrap();
    let urdf = repo().join(fixture["urdf"].as_str().unwrap());
    let floating = fixture["floating"].as_bool().unwrap();
    let model = load_urdf(
        &urdf,
        &LoadOptions {
            floating,
            ..Default::default()
        },
    )
    .unwrap();
    (fixture, model)
}

fn check_fixture(name: &str) {
    let (fixture, model) = load_fixture(name);
    let floating = model.floating();
    assert_eq!(
        model.gravity(),
        DVec3::from_slice(&floats(&fixture["gravity"]))
    );
    let map = dof_map(&model, &fixture);
    let mut data = Data::new(&model);
    let states = fixture["states"].as_array().unwrap();
    assert_eq!(states.len(), 100);
    let mut worst: f64 = 0.0;
    for s in states {
        set_state(&model, &mut data, &map, s);
        let tau_j = floats(&s["tau"]);
        let mut tau = vec![0.0; model.nv];
        let off = if floating { 6 } else { 0 };
        for (k, &d) in map.iter().enumerate().skip(off) {
            tau[d] = tau_j[k - off];
        }
        fwd_position(&model, &mut data);
        fwd_velocity(&model, &mut data);
        aba::aba(&model, &mut data, &tau);
        let qacc_aba = data.qacc.clone();
        let ours = to_mujoco_order(&map, &qacc_aba);
        let theirs = floats(&s["qacc"]);
        let scale = theirs.iter().map(|x| x * x).sum::<f64>().sqrt().max(1.0);
        for (k, (a, b)) in ours.iter().zip(&theirs).enumerate() {
            let rel = (a - b).abs() / scale;
            worst = worst.max(rel);
            assert!(
                rel < 1e-6,
                "{name}: dof {k}: ours {a} vs MuJoCo {b} (relative {rel:e})"
            );
        }
        // Cross-check: the CRBA mass matrix and RNEA reproduce tau from ABA's acceleration.
        crba::crba(&model, &mut data);
        rnea::rnea(&model, &mut data, &qacc_aba);
        let mut mq = vec![0.0; model.nv];
        crba::mul_m(&model, &data.qm, &qacc_aba, &mut mq);
        rnea::bias(&model, &mut data);
        let tscale = tau.iter().map(|x| x.abs()).fold(1.0, f64::max) * 1e-9;
        for d in 0..model.nv {
            assert!(
                (data.qfrc_inverse[d] - tau[d]).abs() < tscale,
                "{name}: rnea(aba(tau)) != tau at dof {d}"
            );
            assert!(
                (mq[d] + data.qfrc_bias[d] - tau[d]).abs() < tscale,
                "{name}: M qacc + C != tau at dof {d}"
            );
        }
        // And the sparse factorisation solves M x = b.
        data.qdamp.iter_mut().for_each(|x| *x = 0.0);
        crba::factor(&model, &mut data);
        let mut x = mq.clone();
        crba::solve(&model, &data.qld, &mut x);
        for d in 0..model.nv {
            assert!(
                (x[d] - qacc_aba[d]).abs() < 1e-8 * scale,
                "{name}: LTDL solve wrong at dof {d}"
            );
        }
    }
    eprintln!("{name}: worst relative difference to MuJoCo {worst:e}");
}

#[test]
fn arm3_matches_mujoco() {
    check_fixture("fd_arm3.json");
}

#[test]
fn wheeled_quad_matches_mujoco() {
    check_fixture("fd_wheeled_quad.json");
}

#[test]
fn go2w_matches_mujoco() {
    check_fixture("fd_go2w.json");
}

#[test]
fn merged_mass_properties_match_mujoco() {
    for name in [
        "fd_arm3.json",
        "fd_wheeled_quad.json",
        "fd_go2w.json",
        "fd_kyon.json",
    ] {
        let (fixture, model) = load_fixture(name);
        let total = fixture["urdf_link_mass_sum"].as_f64().unwrap();
        assert!(
            (model.total_mass() - total).abs() < 1e-9,
            "{name}: total mass {} vs {total}",
            model.total_mass()
        );
        for body in fixture["bodies"].as_array().unwrap() {
            let bname = body["name"].as_str().unwrap();
            let Some(b) = model.body_id(bname) else {
                continue;
            };
            let inertia = model.body_inertia[b];
            let mass = body["mass"].as_f64().unwrap();
            assert!((inertia.mass - mass).abs() < 1e-9, "{name}/{bname}: mass");
            let com = DVec3::from_slice(&floats(&body["com"]));
            assert!(
                (inertia.com() - com).length() < 1e-9,
                "{name}/{bname}: com {:?} vs {com:?}",
                inertia.com()
            );
            let i_mj: Vec<f64> = body["inertia"]
                .as_array()
                .unwrap()
                .iter()
                .flat_map(floats)
                .collect();
            let i_ours = inertia.inertia_at_com();
            for r in 0..3 {
                for c in 0..3 {
                    let a = i_ours.col(c)[r];
                    assert!(
                        (a - i_mj[r * 3 + c]).abs() < 1e-9,
                        "{name}/{bname}: inertia[{r}][{c}] {a} vs {}",
                        i_mj[r * 3 + c]
                    );
                }
            }
        }
    }
}

#[test]
fn kyon_matches_mujoco() {
    check_fixture("fd_kyon.json");
}
