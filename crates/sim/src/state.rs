//! Saving and restoring the part of a [`Data`] that carries over from one step to the next,
//! bit for bit, so that a run stopped and resumed continues exactly as if never stopped.
//! Everything else in `Data` is recomputed at the start of each step.

use glam::{DMat3, DVec3};

use crate::data::{Contact, Data};
use crate::model::Actuator;
use crate::spatial::RigidInertia;

/// A state that could not be read back.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
#[error("{0}")]
pub struct StateError(pub String);

/// Little-endian byte sink.
#[derive(Default, Debug)]
pub struct StateWriter {
    /// The bytes written so far.
    pub bytes: Vec<u8>,
}

impl StateWriter {
    /// A `u64`.
    pub fn u64(&mut self, x: u64) {
        self.bytes.extend_from_slice(&x.to_le_bytes());
    }
    /// An `f64`, bit for bit.
    pub fn f64(&mut self, x: f64) {
        self.u64(x.to_bits());
    }
    /// Raw bytes with their length.
    pub fn raw(&mut self, x: &[u8]) {
        self.u64(x.len() as u64);
        self.bytes.extend_from_slice(x);
    }
    /// A slice of `f64` with its length.
    pub fn f64s(&mut self, x: &[f64]) {
        self.u64(x.len() as u64);
        x.iter().for_each(|v| self.f64(*v));
    }
    /// A slice of `f32` with its length.
    pub fn f32s(&mut self, x: &[f32]) {
        self.u64(x.len() as u64);
        for v in x {
            self.bytes.extend_from_slice(&v.to_bits().to_le_bytes());
        }
    }
    /// A vector.
    pub fn vec3(&mut self, v: DVec3) {
        v.to_array().iter().for_each(|x| self.f64(*x));
    }
}

/// Little-endian byte source; every read names what it was reading when the data ran out.
#[derive(Debug)]
pub struct StateReader<'a> {
    bytes: &'a [u8],
    pos: usize,
}

impl<'a> StateReader<'a> {
    /// Reads from the start of `bytes`.
    pub fn new(bytes: &'a [u8]) -> StateReader<'a> {
        StateReader { bytes, pos: 0 }
    }
    /// Whether every byte has been read.
    pub fn at_end(&self) -> bool {
        self.pos == self.bytes.len()
    }
    fn take(&mut self, n: usize, what: &str) -> Result<&'a [u8], StateError> {
        if self.bytes.len() - self.pos < n {
            return Err(StateError(format!(
                "truncated: {what} needs {n} bytes at offset {}, {} left",
                self.pos,
                self.bytes.len() - self.pos
            )));
        }
        let s = &self.bytes[self.pos..self.pos + n];
        self.pos += n;
        Ok(s)
    }
    /// A `u64`.
    pub fn u64(&mut self, what: &str) -> Result<u64, StateError> {
        Ok(u64::from_le_bytes(
            self.take(8, what)?.try_into().expect("8 bytes"),
        ))
    }
    /// An `f64`.
    pub fn f64(&mut self, what: &str) -> Result<f64, StateError> {
        Ok(f64::from_bits(self.u64(what)?))
    }
    /// A length that must equal `want`.
    fn len(&mut self, want: usize, what: &str) -> Result<(), StateError> {
        let n = self.u64(what)? as usize;
        if n != want {
            return Err(StateError(format!(
                "{what} has {n} entries, this model needs {want}"
            )));
        }
        Ok(())
    }
    /// Raw bytes of exactly `want` length.
    pub fn raw(&mut self, want: usize, what: &str) -> Result<&'a [u8], StateError> {
        self.len(want, what)?;
        self.take(want, what)
    }
    /// `out.len()` values of `f64`.
    pub fn f64s(&mut self, out: &mut [f64], what: &str) -> Result<(), StateError> {
        self.len(out.len(), what)?;
        for x in out.iter_mut() {
            *x = self.f64(what)?;
        }
        Ok(())
    }
    /// `out.len()` values of `f32`.
    pub fn f32s(&mut self, out: &mut [f32], what: &str) -> Result<(), StateError> {
        self.len(out.len(), what)?;
        for x in out.iter_mut() {
            let b = self.take(4, what)?;
            *x = f32::from_bits(u32::from_le_bytes(b.try_into().expect("4 bytes")));
        }
        Ok(())
    }
    /// A vector.
    pub fn vec3(&mut self, what: &str) -> Result<DVec3, StateError> {
        Ok(DVec3::new(
            self.f64(what)?,
            self.f64(what)?,
            self.f64(what)?,
        ))
    }
}

fn write_contacts(w: &mut StateWriter, cs: &[Contact]) {
    w.u64(cs.len() as u64);
    for c in cs {
        w.u64(c.body as u64);
        w.u64(c.geom as u64);
        w.u64(c.feature as u64);
        for v in [c.point, c.normal, c.t1, c.t2] {
            w.vec3(v);
        }
        w.f64(c.gap);
        w.f64(c.friction);
        c.impulse.iter().for_each(|x| w.f64(*x));
    }
}

fn read_contacts(
    r: &mut StateReader,
    out: &mut Vec<Contact>,
    what: &str,
) -> Result<(), StateError> {
    let n = r.u64(what)? as usize;
    if n > crate::data::MAX_CONTACTS {
        return Err(StateError(format!(
            "{what}: {n} contacts, at most {}",
            crate::data::MAX_CONTACTS
        )));
    }
    out.clear();
    for _ in 0..n {
        let mut c = Contact {
            body: r.u64(what)? as usize,
            geom: r.u64(what)? as usize,
            feature: r.u64(what)? as usize,
            ..Contact::default()
        };
        c.point = r.vec3(what)?;
        c.normal = r.vec3(what)?;
        c.t1 = r.vec3(what)?;
        c.t2 = r.vec3(what)?;
        c.gap = r.f64(what)?;
        c.friction = r.f64(what)?;
        for x in c.impulse.iter_mut() {
            *x = r.f64(what)?;
        }
        out.push(c);
    }
    Ok(())
}

impl Data {
    /// Appends what the next step reads of this state (positions, velocities, controls, the
    /// randomised inertias and actuators, contacts for warm starting, solver modes).
    pub fn save_state(&self, w: &mut StateWriter) {
        w.f64(self.time);
        for v in [
            &self.qpos,
            &self.qvel,
            &self.qacc,
            &self.ctrl,
            &self.qfrc_applied,
            &self.qfrc_actuator,
            &self.qfrc_constraint,
        ] {
            w.f64s(v);
        }
        w.u64(self.body_inertia.len() as u64);
        for b in &self.body_inertia {
            w.f64(b.mass);
            w.vec3(b.h);
            b.io.to_cols_array().iter().for_each(|x| w.f64(*x));
        }
        w.u64(self.dof_actuator.len() as u64);
        for a in &self.dof_actuator {
            let (tag, x, y) = match *a {
                Actuator::None => (0, 0.0, 0.0),
                Actuator::Position { kp, kd } => (1, kp, kd),
                Actuator::Velocity { kd } => (2, 0.0, kd),
                Actuator::Torque => (3, 0.0, 0.0),
            };
            w.u64(tag);
            w.f64(x);
            w.f64(y);
        }
        w.f64(self.friction);
        write_contacts(w, &self.contacts);
        write_contacts(w, &self.contacts_prev);
        w.u64(self.body_contact_force.len() as u64);
        self.body_contact_force.iter().for_each(|f| w.vec3(*f));
        let modes: Vec<u8> = self
            .limit_rows
            .iter()
            .zip(&self.dof_sliding)
            .map(|(l, s)| l | (*s as u8) << 4)
            .collect();
        w.raw(&modes);
        for i in &self.dof_impulse {
            i.iter().for_each(|x| w.f64(*x));
        }
        w.u64(self.solver_iterations as u64);
        w.u64(self.solver_rows as u64);
        w.f64(self.solver_residual);
    }

    /// Reads what [`Data::save_state`] wrote into this `Data` (made for the same model).
    pub fn load_state(&mut self, r: &mut StateReader) -> Result<(), StateError> {
        self.time = r.f64("time")?;
        r.f64s(&mut self.qpos, "qpos")?;
        r.f64s(&mut self.qvel, "qvel")?;
        r.f64s(&mut self.qacc, "qacc")?;
        r.f64s(&mut self.ctrl, "ctrl")?;
        r.f64s(&mut self.qfrc_applied, "qfrc_applied")?;
        r.f64s(&mut self.qfrc_actuator, "qfrc_actuator")?;
        r.f64s(&mut self.qfrc_constraint, "qfrc_constraint")?;
        r.len(self.body_inertia.len(), "body_inertia")?;
        for b in self.body_inertia.iter_mut() {
            let mass = r.f64("body_inertia")?;
            let h = r.vec3("body_inertia")?;
            let mut io = [0.0; 9];
            for x in io.iter_mut() {
                *x = r.f64("body_inertia")?;
            }
            *b = RigidInertia {
                mass,
                h,
                io: DMat3::from_cols_array(&io),
            };
        }
        r.len(self.dof_actuator.len(), "dof_actuator")?;
        for a in self.dof_actuator.iter_mut() {
            let tag = r.u64("dof_actuator")?;
            let (x, y) = (r.f64("dof_actuator")?, r.f64("dof_actuator")?);
            *a = match tag {
                0 => Actuator::None,
                1 => Actuator::Position { kp: x, kd: y },
                2 => Actuator::Velocity { kd: y },
                3 => Actuator::Torque,
                t => return Err(StateError(format!("dof_actuator: unknown kind {t}"))),
            };
        }
        self.friction = r.f64("friction")?;
        read_contacts(r, &mut self.contacts, "contacts")?;
        read_contacts(r, &mut self.contacts_prev, "contacts_prev")?;
        r.len(self.body_contact_force.len(), "body_contact_force")?;
        for f in self.body_contact_force.iter_mut() {
            *f = r.vec3("body_contact_force")?;
        }
        let modes = r.raw(self.limit_rows.len(), "solver modes")?;
        for ((l, s), m) in self
            .limit_rows
            .iter_mut()
            .zip(self.dof_sliding.iter_mut())
            .zip(modes)
        {
            *l = m & 0x0f;
            *s = m >> 4 != 0;
        }
        for i in self.dof_impulse.iter_mut() {
            for x in i.iter_mut() {
                *x = r.f64("dof_impulse")?;
            }
        }
        self.solver_iterations = r.u64("solver_iterations")? as usize;
        self.solver_rows = r.u64("solver_rows")? as usize;
        self.solver_residual = r.f64("solver_residual")?;
        Ok(())
    }
}
