//! Per-robot settings (`assets/robots/NAME.toml`): what the recovery task needs that a URDF
//! does not carry. Unknown keys, joints not in the URDF and missing fields are errors that
//! name the file and the key.

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

use serde::{Deserialize, Serialize};

/// Gains and joint properties of a group of joints.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct LegSettings {
    /// PD stiffness (N m / rad).
    pub kp: f64,
    /// PD damping (N m s / rad).
    pub kd: f64,
    /// Action scale `s_p`: target = `s_p a + q_default`.
    pub action_scale: f64,
    /// Rotor inertia (kg m^2).
    pub armature: f64,
    /// Viscous joint damping (N m s / rad).
    pub damping: f64,
    /// Coulomb joint friction (N m).
    pub frictionloss: f64,
}

/// Wheel velocity controller and joint properties.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct WheelSettings {
    /// Velocity gain (N m s / rad).
    pub kd: f64,
    /// Action scale `s_v` (< 1 in the paper): target velocity = `s_v a + qd_default`.
    pub action_scale: f64,
    /// Rotor inertia (kg m^2).
    pub armature: f64,
    /// Viscous joint damping (N m s / rad).
    pub damping: f64,
    /// Coulomb joint friction (N m).
    pub frictionloss: f64,
}

/// Gains for joints matching a pattern (`*` matches any run of characters).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Override {
    /// Joint-name pattern.
    pub joints: String,
    /// PD stiffness.
    pub kp: Option<f64>,
    /// PD damping.
    pub kd: Option<f64>,
    /// Action scale.
    pub action_scale: Option<f64>,
}

/// The contents of a robot settings file.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct RobotSettings {
    /// URDF file, relative to the settings file.
    pub urdf: String,
    /// Name of the base link.
    pub base: String,
    /// Base height standing at the default pose on flat ground (m).
    pub standing_height: f64,
    /// Base height above which an episode can count as recovered (m).
    pub success_height: f64,
    /// Wheel joints (continuous, velocity controlled).
    pub wheel_joints: Vec<String>,
    /// Bodies counted by the body-collision penalty.
    pub collision_bodies: Vec<String>,
    /// Default standing angle of every leg joint (rad).
    pub default_pose: BTreeMap<String, f64>,
    /// Leg PD gains and joint properties.
    pub legs: LegSettings,
    /// Wheel controller and joint properties.
    pub wheels: WheelSettings,
    /// Per-joint overrides.
    #[serde(default)]
    pub overrides: Vec<Override>,
}

/// A settings file that could not be read.
#[derive(Debug, thiserror::Error)]
#[error("{}: {key}: {message}", file.display())]
pub struct SettingsError {
    /// The file.
    pub file: PathBuf,
    /// The key (dotted path) at fault, or `file`.
    pub key: String,
    /// What is wrong.
    pub message: String,
}

/// Whether `name` matches `pattern` (`*` = any run of characters).
pub fn glob_match(pattern: &str, name: &str) -> bool {
    let parts: Vec<&str> = pattern.split('*').collect();
    if parts.len() == 1 {
        return pattern == name;
    }
    let mut rest = name;
    for (i, part) in parts.iter().enumerate() {
        if i == 0 {
            let Some(r) = rest.strip_prefix(part) else {
                return false;
            };
            rest = r;
        } else if i == parts.len() - 1 {
            return rest.ends_with(part);
        } else {
            let Some(pos) = rest.find(part) else {
                return false;
            };
            rest = &rest[pos + part.len()..];
        }
    }
    true
}

impl RobotSettings {
    /// Parses settings text; `file` names the source in errors.
    pub fn parse(text: &str, file: &Path) -> Result<RobotSettings, SettingsError> {
        let settings: RobotSettings = Self::parse_fields(text, file)?;
        settings.validate(file)?;
        Ok(settings)
    }

    fn parse_fields(text: &str, file: &Path) -> Result<RobotSettings, SettingsError> {
        serde_path_to_error::deserialize(toml::Deserializer::new(text)).map_err(|e| {
            // The key path ("legs.kp"), toml's message ("unknown field `x`", "missing field
            // `y`", "invalid type") and the line, on one line.
            let path = e.path().to_string();
            let e = e.into_inner();
            let msg = e.message().to_string();
            let line = e
                .span()
                .map(|s| text[..s.start.min(text.len())].lines().count().max(1));
            let named = msg.split('`').nth(1).map(|k| k.to_string());
            let key = match (path.as_str(), named) {
                // An unknown or missing field: its name, under the table it belongs to.
                (".", Some(k)) => k,
                (p, Some(k)) if msg.starts_with("missing field") => format!("{p}.{k}"),
                (".", None) => "file".into(),
                (p, _) => p.to_string(),
            };
            SettingsError {
                file: file.to_path_buf(),
                key,
                message: match line {
                    Some(l) => format!("{msg} (line {l})"),
                    None => msg,
                },
            }
        })
    }

    /// Checks the numbers a URDF cannot: gains, scales and heights in their ranges.
    fn validate(&self, file: &Path) -> Result<(), SettingsError> {
        let bad = |key: &str, rule: &str, v: f64| SettingsError {
            file: file.to_path_buf(),
            key: key.into(),
            message: format!("must be {rule} (got {v})"),
        };
        let (l, w) = (&self.legs, &self.wheels);
        let mut checks: Vec<(String, &str, f64, bool)> = vec![
            (
                "standing_height".into(),
                "> 0",
                self.standing_height,
                self.standing_height > 0.0,
            ),
            (
                "success_height".into(),
                "> 0",
                self.success_height,
                self.success_height > 0.0,
            ),
            ("legs.kp".into(), ">= 0", l.kp, l.kp >= 0.0),
            ("legs.kd".into(), ">= 0", l.kd, l.kd >= 0.0),
            (
                "legs.action_scale".into(),
                "> 0",
                l.action_scale,
                l.action_scale > 0.0,
            ),
            (
                "legs.armature".into(),
                ">= 0",
                l.armature,
                l.armature >= 0.0,
            ),
            ("legs.damping".into(), ">= 0", l.damping, l.damping >= 0.0),
            (
                "legs.frictionloss".into(),
                ">= 0",
                l.frictionloss,
                l.frictionloss >= 0.0,
            ),
            ("wheels.kd".into(), ">= 0", w.kd, w.kd >= 0.0),
            (
                "wheels.action_scale".into(),
                "> 0",
                w.action_scale,
                w.action_scale > 0.0,
            ),
            (
                "wheels.armature".into(),
                ">= 0",
                w.armature,
                w.armature >= 0.0,
            ),
            ("wheels.damping".into(), ">= 0", w.damping, w.damping >= 0.0),
            (
                "wheels.frictionloss".into(),
                ">= 0",
                w.frictionloss,
                w.frictionloss >= 0.0,
            ),
        ];
        for o in &self.overrides {
            let key = |f: &str| format!("overrides ({}).{f}", o.joints);
            for (f, v, ok) in [
                ("kp", o.kp, o.kp.is_none_or(|x| x >= 0.0)),
                ("kd", o.kd, o.kd.is_none_or(|x| x >= 0.0)),
                (
                    "action_scale",
                    o.action_scale,
                    o.action_scale.is_none_or(|x| x > 0.0),
                ),
            ] {
                let rule = if f == "action_scale" { "> 0" } else { ">= 0" };
                checks.push((key(f), rule, v.unwrap_or(0.0), ok));
            }
        }
        for (k, v) in &self.default_pose {
            checks.push((format!("default_pose.{k}"), "finite", *v, v.is_finite()));
        }
        // NaN fails every comparison above, so `ok` is false for it too.
        match checks.into_iter().find(|c| !c.3 || !c.2.is_finite()) {
            Some((key, rule, v, _)) => Err(bad(&key, rule, v)),
            None => Ok(()),
        }
    }

    /// Reads a settings file.
    pub fn load(path: &Path) -> Result<RobotSettings, SettingsError> {
        let text = std::fs::read_to_string(path).map_err(|e| SettingsError {
            file: path.to_path_buf(),
            key: "file".into(),
            message: e.to_string(),
        })?;
        Self::parse(&text, path)
    }
}
