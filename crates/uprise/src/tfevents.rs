//! A minimal TensorBoard event-file writer (scalars only), so runs open in the viewer people
//! know. Format: TFRecord framing (length, masked CRC-32C, payload, masked CRC-32C) around
//! hand-encoded `Event` protocol buffers.

use std::fs::File;
use std::io::{BufWriter, Write};
use std::path::Path;

/// CRC-32C (Castagnoli), bitwise-reflected polynomial 0x82F63B78.
fn crc32c(data: &[u8]) -> u32 {
    let mut crc = !0u32;
    for &b in data {
        crc ^= b as u32;
        for _ in 0..8 {
            crc = if crc & 1 != 0 {
                (crc >> 1) ^ 0x82F6_3B78
            } else {
                crc >> 1
            };
        }
    }
    !crc
}

fn masked_crc(data: &[u8]) -> u32 {
    let c = crc32c(data);
    (c.rotate_right(15)).wrapping_add(0xA282_EAD8)
}

fn varint(mut v: u64, out: &mut Vec<u8>) {
    while v >= 0x80 {
        out.push((v as u8) | 0x80);
        v >>= 7;
    }
    out.push(v as u8);
}

/// An open event file.
pub struct EventWriter {
    file: BufWriter<File>,
}

impl EventWriter {
    /// Creates `dir/events.out.tfevents.SECONDS.uprise` and writes the version record.
    pub fn create(dir: &Path) -> std::io::Result<EventWriter> {
        let secs = std::time::SystemTime::now()
            .duration_since(std::time::UNIX_EPOCH)
            .map(|d| d.as_secs())
            .unwrap_or(0);
        let file = File::create(dir.join(format!("events.out.tfevents.{secs}.uprise")))?;
        let mut w = EventWriter {
            file: BufWriter::new(file),
        };
        // Event { wall_time = 1, file_version = 3 }.
        let mut ev = Vec::new();
        ev.push(0x09);
        ev.extend_from_slice(&(secs as f64).to_le_bytes());
        ev.push(0x1a);
        let version = b"brain.Event:2";
        varint(version.len() as u64, &mut ev);
        ev.extend_from_slice(version);
        w.record(&ev)?;
        Ok(w)
    }

    fn record(&mut self, data: &[u8]) -> std::io::Result<()> {
        let len = (data.len() as u64).to_le_bytes();
        self.file.write_all(&len)?;
        self.file.write_all(&masked_crc(&len).to_le_bytes())?;
        self.file.write_all(data)?;
        self.file.write_all(&masked_crc(data).to_le_bytes())
    }

    /// Writes one event holding `scalars` at `step`.
    pub fn scalars(&mut self, step: u64, scalars: &[(&str, f64)]) -> std::io::Result<()> {
        // Summary { repeated Value value = 1 }, Value { tag = 1, simple_value = 2 (float) }.
        let mut summary = Vec::new();
        for (tag, v) in scalars {
            let mut value = Vec::new();
            value.push(0x0a);
            varint(tag.len() as u64, &mut value);
            value.extend_from_slice(tag.as_bytes());
            value.push(0x15);
            value.extend_from_slice(&(*v as f32).to_le_bytes());
            summary.push(0x0a);
            varint(value.len() as u64, &mut summary);
            summary.extend_from_slice(&value);
        }
        let wall = std::time::SystemTime::now()
            .duration_since(std::time::UNIX_EPOCH)
            .map(|d| d.as_secs_f64())
            .unwrap_or(0.0);
        // Event { wall_time = 1, step = 2, summary = 5 }.
        let mut ev = Vec::new();
        ev.push(0x09);
        ev.extend_from_slice(&wall.to_le_bytes());
        ev.push(0x10);
        varint(step, &mut ev);
        ev.push(0x2a);
        varint(summary.len() as u64, &mut ev);
        ev.extend_from_slice(&summary);
        self.record(&ev)?;
        self.file.flush()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn crc32c_matches_the_standard_check_value() {
        assert_eq!(crc32c(b"123456789"), 0xE306_9283);
    }

    #[test]
    fn records_are_framed_with_their_lengths() {
        let dir = std::env::temp_dir().join(format!("uprise-tfevents-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let mut w = EventWriter::create(&dir).unwrap();
        w.scalars(3, &[("train/reward", 1.5), ("train/success", 0.25)])
            .unwrap();
        drop(w);
        let path = std::fs::read_dir(&dir)
            .unwrap()
            .next()
            .unwrap()
            .unwrap()
            .path();
        let bytes = std::fs::read(path).unwrap();
        // Walk the records: each length and both CRCs must check out.
        let mut at = 0;
        let mut records = 0;
        while at < bytes.len() {
            let len = u64::from_le_bytes(bytes[at..at + 8].try_into().unwrap()) as usize;
            assert_eq!(
                u32::from_le_bytes(bytes[at + 8..at + 12].try_into().unwrap()),
                masked_crc(&bytes[at..at + 8])
            );
            let data = &bytes[at + 12..at + 12 + len];
            assert_eq!(
                u32::from_le_bytes(bytes[at + 12 + len..at + 16 + len].try_into().unwrap()),
                masked_crc(data)
            );
            at += 16 + len;
            records += 1;
        }
        assert_eq!(records, 2);
        assert!(bytes.windows(12).any(|w| w == b"train/reward"));
        std::fs::remove_dir_all(&dir).ok();
    }
}
