//! The `chs` binary: parses the command line, runs the command, and turns its outcome into
//! the exit code (0, or 1 with `error: ...` on stderr; clap's own usage errors exit 2).
//! Every command's flags and its run are in `src/cli/`.

mod cli;

use clap::Parser;
use cli::{serve::ServeConfig, Cli, Command};
use std::process::ExitCode;

fn main() -> ExitCode {
    let r = match Cli::parse().command {
        Command::Bench(a) => cli::bench::run(a),
        Command::BenchReplan(a) => cli::replan::run(a),
        Command::Dataset(a) => cli::dataset::run(a),
        Command::BenchInference(a) => cli::inference::run(a),
        Command::Serve(a) => ServeConfig::try_from(a).and_then(cli::serve::run),
        Command::Healthcheck(a) => cli::health::run(a),
        Command::Openapi => {
            print!("{}", chs::http::openapi::document());
            Ok(())
        }
    };
    match r {
        Ok(()) => ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("error: {e}");
            ExitCode::FAILURE
        }
    }
}
