//! `--backend`: the library's backends ([`dualpose_train::backend`]) as a command-line option that
//! takes exactly the compiled ones, so a backend that was not compiled in is refused when the
//! arguments are parsed, with the list of those that were.

use burn::tensor::Device;
use clap::builder::{PossibleValuesParser, TypedValueParser};
pub use dualpose_train::backend::{Backend, COMPILED, DEFAULT};

/// The compiled backends as a parser of `--backend` values.
pub fn parser() -> impl TypedValueParser<Value = Backend> {
    let names: Vec<&'static str> = COMPILED.iter().map(|b| b.name()).collect();
    PossibleValuesParser::new(names).try_map(|name| name.parse::<Backend>())
}

/// The `--backend` option shared by every command that runs the network.
#[derive(Debug, Clone, clap::Args)]
pub struct BackendArg {
    /// Backend (those compiled into this binary).
    #[arg(long, default_value = DEFAULT, value_parser = parser())]
    pub backend: Backend,
}

impl BackendArg {
    /// The chosen device.
    pub fn device(&self) -> anyhow::Result<Device> {
        Ok(self.backend.device()?)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use clap::Parser;

    #[derive(Debug, Parser)]
    struct Probe {
        #[command(flatten)]
        backend: BackendArg,
    }

    #[test]
    fn only_compiled_backends_parse() {
        let parsed = Probe::try_parse_from(["probe"]).unwrap();
        assert_eq!(parsed.backend.backend.name(), DEFAULT);
        for b in COMPILED {
            let parsed = Probe::try_parse_from(["probe", "--backend", b.name()]).unwrap();
            assert_eq!(parsed.backend.backend, *b);
        }
        let err = Probe::try_parse_from(["probe", "--backend", "cuda"])
            .unwrap_err()
            .to_string();
        assert!(
            err.contains("cuda") && err.contains("possible values"),
            "{err}"
        );
    }
}
