use glam::{DQuat, DVec3};
use uprise_robot::{Robot, WheelMode};
use uprise_sim::model::{set_free_pose, Options};
use uprise_sim::{step, Data, Plane};
#[test]
fn dbg() {
    for scene in ["standing", "lying"] {
    let mut robot = Robot::load("go2w", WheelMode::Active, Options { solver_iterations: 200, ..Options::default() }).unwrap();
    if std::env::var("NOFL").is_ok() { for d in robot.model.dof.iter_mut() { d.frictionloss = 0.0; } }
    if std::env::var("ONEWHEEL").is_ok() { }
    let model = &robot.model;
    let mut data = Data::new(model);
    data.ctrl.copy_from_slice(&robot.default_ctrl());
    data.qpos.copy_from_slice(&robot.standing_qpos());
    if scene == "lying" { set_free_pose(&mut data.qpos, DVec3::new(0.0, 0.0, 0.5), DQuat::from_rotation_x(std::f64::consts::PI)); }
    let mut hist = vec![];
    for k in 0..400 { step(model, &mut data, &Plane::flat()); if k >= 200 { hist.push(data.solver_iterations); } }
    hist.sort();
    eprintln!("{scene}: sweeps to 1e-5: median {} p90 {} max {} ncon {} z {:.3}", hist[100], hist[180], hist[199], data.contacts.len(), data.qpos[2]);
    }
}
