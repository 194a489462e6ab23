//! What the CLI prints: logging on stderr, the progress bar (hidden off-terminal), and lines on
//! stdout that end the program quietly when the pipe closes.

use std::io::IsTerminal;

use serde_json::Value;

use crate::failure::{Failure, runtime};

/// Logs to stderr at `ERROR` (quiet), `DEBUG` (verbose) or `INFO`, colored on a terminal.
pub fn init_logging(quiet: bool, verbose: bool) {
    let level = if quiet {
        tracing::Level::ERROR
    } else if verbose {
        tracing::Level::DEBUG
    } else {
        tracing::Level::INFO
    };
    let _ = tracing_subscriber::fmt()
        .with_writer(std::io::stderr)
        .with_ansi(std::io::stderr().is_terminal())
        .with_max_level(level)
        .with_target(false)
        .without_time()
        .try_init();
}

/// A progress bar on stderr `"{spinner} <what> [bar] pos/len msg (elapsed, eta)"`, hidden when
/// `quiet` or when stderr is not a terminal.
pub fn progress_bar(what: &str, total: u64, quiet: bool) -> indicatif::ProgressBar {
    if quiet || !std::io::stderr().is_terminal() {
        return indicatif::ProgressBar::hidden();
    }
    let b = indicatif::ProgressBar::new(total);
    b.set_style(
        indicatif::ProgressStyle::with_template(&format!(
            "{{spinner}} {what} [{{bar:30}}] {{pos}}/{{len}} {{msg}} ({{elapsed}}, eta {{eta}})"
        ))
        .unwrap_or_else(|_| indicatif::ProgressStyle::default_bar())
        .progress_chars("=> "),
    );
    b
}

/// Writes one line to stdout. A closed pipe (`taskseq fk ... | head -1`) ends the program quietly
/// with exit code 0, as ripgrep does; any other write error ends it with code 1.
pub fn emit(line: std::fmt::Arguments<'_>) {
    use std::io::Write;
    let mut out = std::io::stdout().lock();
    if let Err(e) = writeln!(out, "{line}").and_then(|()| out.flush()) {
        if e.kind() == std::io::ErrorKind::BrokenPipe {
            std::process::exit(0);
        }
        eprintln!("error: writing to stdout: {e}");
        std::process::exit(1);
    }
}

/// `println!` through [`emit`].
macro_rules! out {
    ($($t:tt)*) => {
        $crate::terminal::emit(format_args!($($t)*))
    };
}
pub(crate) use out;

/// Pretty JSON on stdout.
pub fn print_json(v: &Value) -> Result<(), Failure> {
    let text =
        serde_json::to_string_pretty(v).map_err(|e| runtime(format!("encoding JSON: {e}")))?;
    out!("{text}");
    Ok(())
}
