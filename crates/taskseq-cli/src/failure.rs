//! The one failure type of the CLI: a message and the exit code it ends the program with.
//!
//! 0 success, 2 usage error, 65 bad input content (schedule, CSV, URDF; sysexits EX_DATAERR), 66
//! missing input file (EX_NOINPUT), 1 any other failure.

use taskseq_core::Error;

/// Exit code for bad input content (sysexits EX_DATAERR).
pub const EXIT_DATA: u8 = 65;
/// Exit code for a missing input file (sysexits EX_NOINPUT).
pub const EXIT_NOINPUT: u8 = 66;

/// A failure with its exit code.
#[derive(Debug)]
pub struct Failure {
    /// The exit code.
    pub code: u8,
    /// One line, printed after `error: `.
    pub message: String,
}

impl From<Error> for Failure {
    fn from(e: Error) -> Self {
        let code = if e.is_missing_file() {
            EXIT_NOINPUT
        } else if e.is_bad_input() {
            EXIT_DATA
        } else {
            1
        };
        Failure {
            code,
            message: e.to_string(),
        }
    }
}

/// Any other failure (exit code 1).
pub fn runtime(message: impl Into<String>) -> Failure {
    Failure {
        code: 1,
        message: message.into(),
    }
}

/// A usage error (exit code 2): a flag's value, or flags that conflict.
pub fn usage(message: impl Into<String>) -> Failure {
    Failure {
        code: 2,
        message: message.into(),
    }
}

/// Bad input content (exit code 65), the message prefixed with the file it is about.
pub fn bad_data(file: &std::path::Path, message: impl std::fmt::Display) -> Failure {
    Failure {
        code: EXIT_DATA,
        message: format!("{}: {message}", file.display()),
    }
}
