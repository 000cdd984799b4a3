//! Runs `conegrid ...` command lines through the built binary, as a user would (included
//! by tests with `#[path = "support/cli.rs"] mod cli_support;`).
#![allow(dead_code)]

use std::process::Command;

/// Runs one command line (words separated by spaces, no quoting; the first word is
/// `conegrid`) and returns its stdout, or its stderr as the error.
pub fn run_command(cmd: &str) -> Result<String, String> {
    let words: Vec<&str> = cmd.split_whitespace().collect();
    assert_eq!(
        words.first(),
        Some(&"conegrid"),
        "not a conegrid command: {cmd}"
    );
    let out = Command::new(env!("CARGO_BIN_EXE_conegrid"))
        .args(&words[1..])
        .output()
        .map_err(|e| format!("{cmd}: {e}"))?;
    if out.status.success() {
        Ok(String::from_utf8_lossy(&out.stdout).into_owned())
    } else {
        Err(format!("{cmd}: {}", String::from_utf8_lossy(&out.stderr)))
    }
}
