//! Bodies on generated terrains: resting across a stair edge, rolling down a slope.

mod scenes;

use glam::{DQuat, DVec3};
use scenes::*;
use uprise_sim::model::{set_free_pose, Options};
use uprise_sim::{step, Data, Ground, Terrain, TerrainConfig, TerrainKind};

#[test]
fn box_resting_across_a_stair_edge_stays_put() {
    let cfg = TerrainConfig::default();
    let terrain = Terrain::generate(&[TerrainKind::Stairs], 0.5, 1, 1, 0, &cfg);
    // The tread from x = -3.4 to -3.1 (the second step, 0.3 m wide): a 0.3 m box whose centre
    // is 5 cm inside the tread's outer edge (x = -3.4) rests on the tread and on that edge,
    // overhanging the lower step by 0.1 m.
    let (z_top, _) = terrain.height_normal(-3.3, 0.0);
    let (z_low, _) = terrain.height_normal(-3.55, 0.0);
    assert!(z_top - z_low > 0.1, "no step there: {z_low} .. {z_top}");
    let half = DVec3::new(0.15, 0.1, 0.05);
    let model = free_box(2.0, half, Options::default());
    let mut data = Data::new(&model);
    set_free_pose(
        &mut data.qpos,
        DVec3::new(-3.35, 0.0, z_top + half.z + 0.001),
        DQuat::IDENTITY,
    );
    while data.time < 1.0 {
        step(&model, &mut data, &terrain);
    }
    let rest = DVec3::from_slice(&data.qpos[..3]);
    while data.time < 6.0 {
        step(&model, &mut data, &terrain);
    }
    let moved = (DVec3::from_slice(&data.qpos[..3]) - rest).length();
    let tilt = (data.xrot[0].z_axis.z).acos();
    eprintln!(
        "box on the stair edge: rests at z {:.4} (step top {z_top:.3}), tilt {tilt:.4} rad, moved {:.3} mm in 5 s",
        rest.z,
        moved * 1e3
    );
    assert!(
        (rest.z - (z_top + half.z)).abs() < 0.003,
        "box not on the step: {}",
        rest.z
    );
    assert!(tilt < 0.01, "box tipped by {tilt} rad");
    assert!(moved < 0.001, "box moved {moved} m");
}

#[test]
fn sphere_rolls_down_a_generated_slope_at_the_analytic_rate() {
    let cfg = TerrainConfig::default();
    let terrain = Terrain::generate(&[TerrainKind::Slopes], 0.5, 1, 1, 0, &cfg);
    let slope = 0.2 + 0.4 * 0.5;
    let angle = f64::atan(slope);
    let (r, m) = (0.05, 0.5);
    let model = ball(r, m);
    let mut data = Data::new(&model);
    // On the face rising towards +x from the tile's -x edge: start high on it, roll towards -x.
    let (x0, y0) = (-2.0, 0.0);
    let (z, n) = terrain.height_normal(x0, y0);
    assert!(
        (n.z - angle.cos()).abs() < 1e-6,
        "not on a face of the slope: n {n:?}"
    );
    set_free_pose(
        &mut data.qpos,
        DVec3::new(x0, y0, z) + n * r,
        DQuat::IDENTITY,
    );
    let down = DVec3::new(-angle.cos(), 0.0, -angle.sin());
    let mut s = [0.0; 3];
    for (k, t) in [0.1, 0.3, 0.5].into_iter().enumerate() {
        while data.time < t - 1e-9 {
            step(&model, &mut data, &terrain);
        }
        s[k] = DVec3::from_slice(&data.qpos[..3]).dot(down);
    }
    let a = (s[2] - 2.0 * s[1] + s[0]) / (0.2 * 0.2);
    let want = 5.0 / 7.0 * 9.81 * angle.sin();
    eprintln!(
        "sphere on a {:.0}% slope: a = {a:.4} m/s^2, analytic {want:.4}",
        slope * 100.0
    );
    assert!(
        (a - want).abs() / want < 0.05,
        "rolling acceleration {a} vs {want}"
    );
}
