//! The `navfuse` command line: a thin edge over the library (argument parsing, files, wall clock).
//! The modules under `src/cli/` belong to this binary only.

mod cli;

use clap::Parser;

fn main() -> std::process::ExitCode {
    tracing_subscriber::fmt()
        .with_writer(std::io::stderr)
        .with_env_filter(
            tracing_subscriber::EnvFilter::try_from_default_env()
                .unwrap_or_else(|_| tracing_subscriber::EnvFilter::new("warn")),
        )
        .init();
    let args = cli::Cli::parse();
    match cli::run(args) {
        Ok(()) => std::process::ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("navfuse: error: {e:#}");
            std::process::ExitCode::FAILURE
        }
    }
}
