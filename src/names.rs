//! Text from a curriculum or a flag that becomes a file name, a Slurm job name or a line of a
//! batch script: checked here against one safe set, or quoted for the shell that reads it.
//! Curricula travel with papers and repositories; running one must never run anything else.

use std::path::Path;

/// The longest name a curriculum or stage may have (a run directory adds a date and a seed,
/// and a file name has 255 bytes).
pub const MAX_NAME: usize = 64;

/// Why `text` is not a safe name, or `None`: 1 to [`MAX_NAME`] characters of ASCII letters,
/// digits and `._+-`, starting with a letter or a digit (so never `.`, `..` or an option).
pub fn unsafe_name(text: &str) -> Option<String> {
    let first_ok = text.chars().next().is_some_and(|c| c.is_ascii_alphanumeric());
    if text.is_empty() {
        return Some("it is empty".into());
    }
    if text.chars().count() > MAX_NAME {
        return Some(format!("it has {} characters, more than {MAX_NAME}", text.chars().count()));
    }
    if let Some(c) = text.chars().find(|&c| !(c.is_ascii_alphanumeric() || "._+-".contains(c))) {
        return Some(format!("it holds {c:?}"));
    }
    if !first_ok {
        return Some("it does not start with a letter or a digit".into());
    }
    None
}

/// `text` in single quotes for a POSIX shell: nothing inside is expanded.
pub fn shell_quote(text: &str) -> String {
    format!("'{}'", text.replace('\'', r"'\''"))
}

/// Why `value` cannot stand on one `#SBATCH` line, or `None`: a control character (a newline
/// would end the comment and start a command).
pub fn unsafe_script_line(value: &str) -> Option<String> {
    value.chars().find(|c| c.is_control()).map(|c| format!("it holds the control character {c:?}"))
}

/// Why `path` cannot be written into a batch script's `#SBATCH` lines, or `None`: sbatch
/// splits those lines at white space and the shell ends them at a newline, so only plain
/// path characters pass.
pub fn unsafe_script_path(path: &Path) -> Option<String> {
    let Some(text) = path.to_str() else {
        return Some("it is not valid UTF-8".into());
    };
    text.chars()
        .find(|&c| !(c.is_ascii_alphanumeric() || "/._+-=,@%~".contains(c)))
        .map(|c| format!("it holds {c:?}"))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn names_are_a_safe_set() {
        for good in ["shooters", "catch+dodge", "toy_sequential", "a.b-c", "0"] {
            assert_eq!(unsafe_name(good), None, "{good}");
        }
        for bad in
            ["", ".", "..", "-x", "x\ntouch PWNED\n#", "a b", "a/b", "$(id)", "`id`", "a;b", "é"]
        {
            assert!(unsafe_name(bad).is_some(), "{bad:?}");
        }
        assert!(unsafe_name(&"a".repeat(MAX_NAME)).is_none());
        assert!(unsafe_name(&"a".repeat(MAX_NAME + 1)).unwrap().contains("more than"));
    }

    #[test]
    fn quoting_survives_a_real_shell() {
        for text in ["plain", "it's", "$(touch x)", "`id`", "a\nb", "'; rm -rf /; '", "\\"] {
            let out = std::process::Command::new("sh")
                .arg("-c")
                .arg(format!("printf %s {}", shell_quote(text)))
                .output()
                .unwrap();
            assert_eq!(String::from_utf8(out.stdout).unwrap(), text);
        }
    }

    #[test]
    fn script_lines_and_paths() {
        assert!(unsafe_script_line("--account=rl").is_none());
        assert!(unsafe_script_line("--account=rl\ntouch PWNED").is_some());
        assert!(unsafe_script_line("x\r").is_some());
        assert!(unsafe_script_path(Path::new("/home/me/checkpoints/shooters-sweep")).is_none());
        assert!(unsafe_script_path(Path::new("/tmp/a b")).is_some());
        assert!(unsafe_script_path(Path::new("/tmp/a\n#")).is_some());
    }
}
