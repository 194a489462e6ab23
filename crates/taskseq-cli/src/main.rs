//! `taskseq`: the command-line shell around taskseq-core.
//!
//! It parses arguments (`flags`), sets up logging and the progress bar (`terminal`), runs one
//! command (`cmd/`, one file each), writes outputs atomically (`output`) and never over an input
//! (`guard`), and turns errors into one line and an exit code (`failure`): 0 success, 2 usage
//! error, 65 bad input content (schedule, CSV, URDF), 66 missing input file, 1 any other failure.
//! It never panics on bad input.

mod cmd;
mod failure;
mod figures;
mod flags;
mod guard;
mod output;
mod terminal;

use std::process::ExitCode;

use clap::Parser;

fn main() -> ExitCode {
    let cli = match flags::Cli::try_parse() {
        Ok(c) => c,
        Err(e) => {
            let _ = e.print();
            return ExitCode::from(if e.use_stderr() { 2 } else { 0 });
        }
    };
    terminal::init_logging(cli.quiet, cli.verbose);
    match cli.command.run(cli.quiet) {
        Ok(()) => ExitCode::SUCCESS,
        Err(f) => {
            eprintln!("error: {}", f.message);
            ExitCode::from(f.code)
        }
    }
}
