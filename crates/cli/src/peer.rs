//! The peers: the original implementations' scripts (`../shared/peers/`) run in their
//! Python venv beside the engine, each printing its figure as `key=value` on stdout.

use std::path::Path;
use std::process::Command;

/// Runs `cmd` (a peer `script` and its arguments) and returns the number it printed as
/// `key=value`; a failure names the script with what it printed.
pub fn figure(cmd: Command, script: &Path, key: &str) -> crate::CliResult<f64> {
    Ok(figures(cmd, script, &[key])?[0])
}

/// As [`figure`], several numbers of one run, in the order of `keys`.
pub fn figures(mut cmd: Command, script: &Path, keys: &[&str]) -> crate::CliResult<Vec<f64>> {
    let program = cmd.get_program().to_owned();
    let o = cmd
        .output()
        .map_err(|e| format!("cannot run {}: {e}", Path::new(&program).display()))?;
    let text = String::from_utf8_lossy(&o.stdout);
    if !o.status.success() {
        return Err(format!(
            "{} failed ({}): {}{}",
            script.display(),
            o.status,
            text,
            String::from_utf8_lossy(&o.stderr)
        )
        .into());
    }
    eprintln!("peer: {}", text.trim());
    keys.iter()
        .map(|key| {
            let prefix = format!("{key}=");
            text.split_whitespace()
                .find_map(|t| t.strip_prefix(prefix.as_str()))
                .and_then(|v| v.parse().ok())
                .ok_or_else(|| format!("no {key} in the peer's output: {text}").into())
        })
        .collect()
}
