//! What can go wrong in `host-sim`, one kind per exit code (the README lists them):
//!
//! | code | kind |
//! |---|---|
//! | 0 | the command did what it was asked |
//! | 1 | [`Error::Run`]: the run itself failed (start-up over the bus, a lockstep peer lost, the jitter check); or, with the outputs written, a joint left its bounds or the control cycle latched a fault (`run`, `drives`, `controller`) |
//! | 2 | [`Error::Scenario`], [`Error::Config`], [`Error::Can`]: the scenario file, the controller configuration it gives, or the CAN interface named on the command line cannot be used; nothing ran |
//! | 3 | [`Error::Io`]: an output could not be written |
//! | 130 | stopped by SIGINT or SIGTERM: `run` after writing what it had (`"interrupted": true`), `controller` (and `run --can`) after zero torque and Estop reached the bus |

use std::path::PathBuf;

use crate::can::CanOpenError;
use crate::scenario::ScenarioError;

/// A `host-sim` failure.
#[derive(Debug, thiserror::Error)]
pub enum Error {
    /// The scenario file cannot be used.
    #[error(transparent)]
    Scenario(#[from] ScenarioError),
    /// The controller rejects the configuration the scenario gives it.
    #[error("{file}: {message}")]
    Config {
        /// The scenario file.
        file: String,
        /// What is wrong, naming the field.
        message: String,
    },
    /// The CAN interface cannot be used.
    #[error(transparent)]
    Can(#[from] CanOpenError),
    /// The run failed while it went.
    #[error("{0}")]
    Run(String),
    /// An output could not be written.
    #[error("{}: {err}", path.display())]
    Io {
        /// The file or folder.
        path: PathBuf,
        /// Why.
        #[source]
        err: std::io::Error,
    },
}

impl Error {
    /// The process exit code of this kind.
    pub fn exit_code(&self) -> u8 {
        match self {
            Self::Run(_) => 1,
            Self::Scenario(_) | Self::Config { .. } | Self::Can(_) => 2,
            Self::Io { .. } => 3,
        }
    }

    /// An I/O error on `path`.
    pub fn io(path: impl Into<PathBuf>, err: std::io::Error) -> Self {
        Self::Io {
            path: path.into(),
            err,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn each_kind_has_its_exit_code_and_says_where() {
        let io = Error::io("out/x/trace.csv", std::io::Error::other("disk full"));
        assert_eq!(
            (io.exit_code(), io.to_string()),
            (3, "out/x/trace.csv: disk full".into())
        );
        let cfg = Error::Config {
            file: "a.toml".into(),
            message: "controller.joint[1].k4 = 0.5 must be > 0.5".into(),
        };
        assert_eq!(cfg.exit_code(), 2);
        assert_eq!(
            cfg.to_string(),
            "a.toml: controller.joint[1].k4 = 0.5 must be > 0.5"
        );
        assert_eq!(Error::Run("lockstep lost".into()).exit_code(), 1);
    }
}
