//! Writes that never leave a half-written file behind.

use std::io::Write;
use std::path::Path;

use crate::{Error, Result};

/// The longest part of a file name [`file_name_safe`] makes (a grid value can be any length;
/// a file name has 255 bytes).
const FILE_NAME_PART: usize = 96;

/// `text` as part of a file name: ASCII letters, digits and `.=-_` kept, anything else `_`,
/// at most [`FILE_NAME_PART`] characters, never starting with `.` (so never `.` or `..`).
pub fn file_name_safe(text: &str) -> String {
    text.chars()
        .take(FILE_NAME_PART)
        .enumerate()
        .map(|(i, c)| {
            let kept = c.is_ascii_alphanumeric() || (".=-_".contains(c) && !(i == 0 && c == '.'));
            if kept { c } else { '_' }
        })
        .collect()
}

/// `text` as a lower-case figure or table name: [`file_name_safe`] with every character but
/// letters and digits `_` (`SpaceInvaders m1` -> `spaceinvaders_m1`).
pub fn slug(text: &str) -> String {
    file_name_safe(text)
        .chars()
        .map(|c| if c.is_ascii_alphanumeric() { c.to_ascii_lowercase() } else { '_' })
        .collect()
}

/// Seconds since the Unix epoch (0 if the clock is before it).
pub fn unix_now() -> u64 {
    std::time::SystemTime::now()
        .duration_since(std::time::UNIX_EPOCH)
        .map(|d| d.as_secs())
        .unwrap_or(0)
}

/// Writes `bytes` to `path` atomically (see [`write_atomic_with`]).
pub fn write_atomic(path: &Path, bytes: &[u8]) -> Result<()> {
    write_atomic_with(path, |w| w.write_all(bytes))
}

/// Writes what `fill` produces to a temporary file beside `path`, flushes it to disk, then
/// renames it over `path`. A crash or a full disk leaves the previous file intact.
pub fn write_atomic_with(
    path: &Path,
    fill: impl FnOnce(&mut dyn Write) -> std::io::Result<()>,
) -> Result<()> {
    let dir = path.parent().filter(|p| !p.as_os_str().is_empty()).unwrap_or(Path::new("."));
    std::fs::create_dir_all(dir).map_err(|e| Error::io(dir, e))?;
    let name = path.file_name().map(|n| n.to_string_lossy().into_owned()).unwrap_or_default();
    let tmp = dir.join(format!(".{name}.tmp-{}", std::process::id()));
    let result = (|| -> std::io::Result<()> {
        let f = std::fs::File::create(&tmp)?;
        let mut w = std::io::BufWriter::with_capacity(1 << 22, f);
        fill(&mut w)?;
        let f = w.into_inner().map_err(|e| e.into_error())?;
        f.sync_all()?;
        std::fs::rename(&tmp, path)?;
        if let Ok(d) = std::fs::File::open(dir) {
            let _ = d.sync_all();
        }
        Ok(())
    })();
    result.map_err(|e| {
        let _ = std::fs::remove_file(&tmp);
        Error::io(path, e)
    })
}

#[cfg(test)]
mod tests {
    #[test]
    fn file_name_parts_stay_one_short_component() {
        use super::file_name_safe;
        assert_eq!(file_name_safe("learning_rate=0.001"), "learning_rate=0.001");
        assert_eq!(file_name_safe(".."), "_.");
        assert_eq!(file_name_safe("../../etc/x"), "_._.._etc_x");
        assert_eq!(file_name_safe("a\nb $(id)"), "a_b___id_");
        assert_eq!(file_name_safe(&"x".repeat(1000)).len(), super::FILE_NAME_PART);
    }
}
