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
    /// Stall torque of the motors' torque-speed line (N m; Isaac Lab's DC motor
    /// `saturation_effort`): torque falls linearly to zero at the URDF's velocity limit.
    /// Absent: the torque range is the effort limit at any speed.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub saturation_effort: Option<f64>,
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
    /// Stall torque of the motors' torque-speed line (N m; Isaac Lab's DC motor
    /// `saturation_effort`): torque falls linearly to zero at the URDF's velocity limit.
    /// Absent: the torque range is the effort limit at any speed.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub saturation_effort: Option<f64>,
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
    /// Stall torque of the torque-speed line (N m).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub saturation_effort: Option<f64>,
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
        // A syntax error has no key: it is named by its line.
        if let Err(e) = text.parse::<toml::Table>() {
            let line = e.span().map_or(0, |s| {
                text[..s.start.min(text.len())].matches('\n').count() + 1
            });
            return Err(SettingsError {
                file: file.to_path_buf(),
                key: format!("line {line}"),
                message: e.message().trim_end().to_string(),
            });
        }
        serde_path_to_error::deserialize(toml::Deserializer::new(text)).map_err(|e| {
            // The key path ("legs.kp"), toml's message ("unknown field `x`", "missing field
            // `y`", "invalid type") and the line, on one line.
            let path = e.path().to_string();
            let e = e.into_inner();
            let msg = plain_types(e.message());
            let line = e
                .span()
                .map(|s| text[..s.start.min(text.len())].matches('\n').count() + 1);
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
        let (l, w) = (&self.legs, &self.wheels);
        let mut positive = vec![
            ("standing_height".to_string(), self.standing_height),
            ("success_height".to_string(), self.success_height),
            ("legs.action_scale".to_string(), l.action_scale),
            ("wheels.action_scale".to_string(), w.action_scale),
        ];
        positive.extend(
            l.saturation_effort
                .map(|v| ("legs.saturation_effort".into(), v)),
        );
        positive.extend(
            w.saturation_effort
                .map(|v| ("wheels.saturation_effort".into(), v)),
        );
        let mut nonnegative = vec![
            ("legs.kp".to_string(), l.kp),
            ("legs.kd".to_string(), l.kd),
            ("legs.armature".to_string(), l.armature),
            ("legs.damping".to_string(), l.damping),
            ("legs.frictionloss".to_string(), l.frictionloss),
            ("wheels.kd".to_string(), w.kd),
            ("wheels.armature".to_string(), w.armature),
            ("wheels.damping".to_string(), w.damping),
            ("wheels.frictionloss".to_string(), w.frictionloss),
        ];
        for o in &self.overrides {
            let key = |f: &str| format!("overrides ({}).{f}", o.joints);
            positive.extend(o.action_scale.map(|v| (key("action_scale"), v)));
            positive.extend(o.saturation_effort.map(|v| (key("saturation_effort"), v)));
            nonnegative.extend(o.kp.map(|v| (key("kp"), v)));
            nonnegative.extend(o.kd.map(|v| (key("kd"), v)));
        }
        let bad = |key: &str, rule: &str, v: f64| SettingsError {
            file: file.to_path_buf(),
            key: key.into(),
            message: format!("must be {rule} (got {v})"),
        };
        // `!(v > 0)` rather than `v <= 0`, so that NaN fails too.
        if let Some((k, v)) = positive.iter().find(|(_, v)| !(*v > 0.0 && v.is_finite())) {
            return Err(bad(k, "> 0", *v));
        }
        if let Some((k, v)) = nonnegative
            .iter()
            .find(|(_, v)| !(*v >= 0.0 && v.is_finite()))
        {
            return Err(bad(k, ">= 0", *v));
        }
        if let Some((k, v)) = self.default_pose.iter().find(|(_, v)| !v.is_finite()) {
            return Err(bad(&format!("default_pose.{k}"), "finite", *v));
        }
        // The criterion asks for the base above `success_height`: at or above the standing
        // height no episode at the default pose could pass.
        if self.success_height >= self.standing_height {
            return Err(bad(
                "success_height",
                &format!("below standing_height ({})", self.standing_height),
                self.success_height,
            ));
        }
        Ok(())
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

/// A deserialiser's message with Rust's type names in words: "expected usize" reads
/// "expected a whole number (0 or more)", so a user needs no Rust to read it.
pub fn plain_types(message: &str) -> String {
    const WORDS: [(&str, &str); 12] = [
        ("usize", "a whole number (0 or more)"),
        ("u64", "a whole number (0 or more)"),
        ("u32", "a whole number (0 or more)"),
        ("u16", "a whole number (0 or more)"),
        ("u8", "a whole number (0 or more)"),
        ("isize", "a whole number"),
        ("i64", "a whole number"),
        ("i32", "a whole number"),
        ("i16", "a whole number"),
        ("i8", "a whole number"),
        ("f64", "a number"),
        ("f32", "a number"),
    ];
    let mut out = message.to_string();
    for (rust, words) in WORDS {
        let from = format!("expected {rust}");
        let mut at = 0;
        while let Some(i) = out[at..].find(&from).map(|i| i + at) {
            let end = i + from.len();
            // Whole words only ("expected u8" is not the start of "expected u8x").
            if out[end..].starts_with(|c: char| c.is_ascii_alphanumeric() || c == '_') {
                at = end;
                continue;
            }
            let to = format!("expected {words}");
            out.replace_range(i..end, &to);
            at = i + to.len();
        }
    }
    out
}

#[cfg(test)]
mod tests {
    use super::plain_types;

    #[test]
    fn rust_type_names_read_as_words() {
        assert_eq!(
            plain_types("invalid type: string \"abc\", expected usize"),
            "invalid type: string \"abc\", expected a whole number (0 or more)"
        );
        assert_eq!(
            plain_types("invalid type: boolean `true`, expected f32 (line 3)"),
            "invalid type: boolean `true`, expected f32 (line 3)".replace("f32", "a number")
        );
        // Only whole words, and every occurrence.
        assert_eq!(plain_types("expected u8x"), "expected u8x");
        assert_eq!(
            plain_types("expected i64 or expected i64"),
            "expected a whole number or expected a whole number"
        );
        assert_eq!(plain_types("expected a boolean"), "expected a boolean");
    }
}
