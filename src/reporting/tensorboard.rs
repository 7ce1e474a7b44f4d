//! The episode log as TensorBoard scalars: `RUN/tb/events.out.tfevents.uga`. The trainer
//! rewrites it whole from `episodes.jsonl` when a session starts (a resume that cuts the log
//! back cuts the scalars back too) and then appends each checkpoint's new records
//! ([`EventWriter`]), so a checkpoint costs what is new; `uga report` rewrites it whole. Either
//! way it matches the log. `tensorboard --logdir RUN/tb`
//! (or a sweep's directory) shows them.
//!
//! Written by hand: the file is TFRecord framing (length, masked CRC-32C of the length, data,
//! masked CRC-32C of the data) around `tensorflow.Event` protobuf messages, of which a scalar
//! needs five fields. The Rust crates for this either compile TensorBoard's protos at build
//! time (`tboard`, which needs `protoc` installed) or are unmaintained (`tensorboard-rs`,
//! protobuf 2); tests/tensorboard.rs reads the file back with TensorBoard's own reader.

use std::io::Write;
use std::path::{Path, PathBuf};

use crate::Result;
use crate::run_dir::{EpisodeRecord, read_log};

/// Where a run's event file goes.
pub fn event_file(run_dir: &Path) -> PathBuf {
    run_dir.join("tb").join("events.out.tfevents.uga")
}

/// Rewrites the run's event file from its episode log: per training episode
/// `train/GAME/return`, `train/GAME/length`, `train/epsilon` and, once learning has started,
/// `train/loss`; per evaluation (the episodes of one game at one step)
/// `eval/GAME/mean_return`. Steps are the run's agent steps.
pub fn write(run_dir: &Path) -> Result<PathBuf> {
    let log = run_dir.join("episodes.jsonl");
    let records = if log.exists() { read_log(&log)? } else { Vec::new() };
    let path = event_file(run_dir);
    let mut bytes = Vec::new();
    let start = records.first().map_or(0.0, |r| r.wall_s);
    frame(&mut bytes, &event(start, 0, Body::Version("brain.Event:2")));
    for (time, step, tag, value) in scalars(&records) {
        frame(&mut bytes, &event(time, step, Body::Scalar(&tag, value)));
    }
    crate::fsutil::write_atomic(&path, &bytes)?;
    Ok(path)
}

/// A run's event file kept up to date as its log grows.
pub struct EventWriter {
    path: PathBuf,
}

impl EventWriter {
    /// Rewrites the event file from the run's log as it stands, to append to from then on.
    pub fn open(run_dir: &Path) -> Result<Self> {
        Ok(Self { path: write(run_dir)? })
    }

    /// Appends the scalars of `records`, the log's records since the last append (whole
    /// evaluations: the trainer logs an evaluation's records together).
    pub fn append(&mut self, records: &[EpisodeRecord]) -> Result<()> {
        if records.is_empty() {
            return Ok(());
        }
        let mut bytes = Vec::new();
        for (time, step, tag, value) in scalars(records) {
            frame(&mut bytes, &event(time, step, Body::Scalar(&tag, value)));
        }
        let io = |e| crate::Error::io(&self.path, e);
        let mut f = std::fs::OpenOptions::new().append(true).open(&self.path).map_err(io)?;
        f.write_all(&bytes).and_then(|_| f.sync_data()).map_err(io)
    }
}

/// `(wall time, step, tag, value)` of every scalar, in log order.
fn scalars(records: &[EpisodeRecord]) -> Vec<(f64, u64, String, f32)> {
    let mut out = Vec::new();
    let mut i = 0;
    while i < records.len() {
        let r = &records[i];
        let (t, s) = (r.wall_s, r.agent_steps);
        if r.kind == "eval" {
            // One evaluation: the records of one game at one step (a stage-end evaluation
            // apart from a periodic one at the same step).
            let mut j = i;
            while j < records.len()
                && records[j].kind == "eval"
                && records[j].game == r.game
                && records[j].agent_steps == s
                && records[j].stage_end == r.stage_end
            {
                j += 1;
            }
            let mean = records[i..j].iter().map(|e| e.raw_return).sum::<f64>() / (j - i) as f64;
            out.push((t, s, format!("eval/{}/mean_return", r.game), mean as f32));
            i = j;
            continue;
        }
        out.push((t, s, format!("train/{}/return", r.game), r.raw_return as f32));
        out.push((t, s, format!("train/{}/length", r.game), r.length_steps as f32));
        out.push((t, s, "train/epsilon".into(), r.epsilon));
        if let Some(loss) = r.mean_loss {
            out.push((t, s, "train/loss".into(), loss));
        }
        if let Some(penalty) = r.ewc_penalty {
            out.push((t, s, "train/ewc_penalty".into(), penalty));
        }
        i += 1;
    }
    out
}

enum Body<'a> {
    Version(&'a str),
    Scalar(&'a str, f32),
}

/// A `tensorflow.Event`: `wall_time` (1, double), `step` (2, int64), then `file_version`
/// (3, string) or `summary` (5) holding one `Summary.Value` (1) of `tag` (1) and
/// `simple_value` (2, float).
fn event(wall_time: f64, step: u64, body: Body) -> Vec<u8> {
    let mut e = vec![0x09];
    e.extend_from_slice(&wall_time.to_le_bytes());
    e.push(0x10);
    varint(&mut e, step);
    match body {
        Body::Version(v) => bytes_field(&mut e, 3, v.as_bytes()),
        Body::Scalar(tag, value) => {
            let mut v = Vec::new();
            bytes_field(&mut v, 1, tag.as_bytes());
            v.push(0x15);
            v.extend_from_slice(&value.to_le_bytes());
            let mut summary = Vec::new();
            bytes_field(&mut summary, 1, &v);
            bytes_field(&mut e, 5, &summary);
        }
    }
    e
}

fn varint(out: &mut Vec<u8>, mut v: u64) {
    while v >= 0x80 {
        out.push((v as u8) | 0x80);
        v >>= 7;
    }
    out.push(v as u8);
}

/// A length-delimited field (wire type 2).
fn bytes_field(out: &mut Vec<u8>, field: u8, data: &[u8]) {
    out.push((field << 3) | 2);
    varint(out, data.len() as u64);
    out.extend_from_slice(data);
}

/// TFRecord's checksum: CRC-32C, rotated and offset.
fn masked_crc(data: &[u8]) -> u32 {
    let crc = crc32c::crc32c(data);
    crc.rotate_right(15).wrapping_add(0xa282_ead8)
}

/// One TFRecord: length, its masked CRC, the data, its masked CRC.
fn frame(out: &mut Vec<u8>, data: &[u8]) {
    let len = (data.len() as u64).to_le_bytes();
    out.extend_from_slice(&len);
    out.extend_from_slice(&masked_crc(&len).to_le_bytes());
    out.extend_from_slice(data);
    out.extend_from_slice(&masked_crc(data).to_le_bytes());
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_checksum_is_tfrecords_masked_crc32c() {
        // CRC-32C of "123456789" is 0xE3069283 (RFC 3720's check value).
        assert_eq!(crc32c::crc32c(b"123456789"), 0xe306_9283);
        assert_eq!(
            masked_crc(b"123456789"),
            0xe306_9283u32.rotate_right(15).wrapping_add(0xa282_ead8)
        );
        let mut v = Vec::new();
        varint(&mut v, 300);
        assert_eq!(v, [0xac, 0x02]);
    }

    #[test]
    fn a_training_episode_gives_its_loss_and_ewc_penalty_where_it_has_them() {
        let record = |ewc_penalty| EpisodeRecord {
            kind: "train".into(),
            stage: "b".into(),
            game: "ToyShoot".into(),
            episode: 1,
            agent_steps: 40,
            frames: 40,
            raw_return: 2.0,
            clipped_return: 2.0,
            length_steps: 10,
            length_frames: 10,
            truncated: false,
            mean_loss: Some(0.5),
            ewc_penalty,
            epsilon: 0.1,
            wall_s: 1.0,
            steps_per_s: 40.0,
            stage_end: false,
        };
        let tags = |r| scalars(&[r]).into_iter().map(|s| (s.2, s.3)).collect::<Vec<_>>();
        let with = tags(record(Some(0.25)));
        assert!(with.contains(&("train/loss".into(), 0.5)), "{with:?}");
        assert!(with.contains(&("train/ewc_penalty".into(), 0.25)), "{with:?}");
        assert!(!tags(record(None)).iter().any(|t| t.0 == "train/ewc_penalty"));
    }
}
