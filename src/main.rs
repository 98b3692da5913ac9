use std::process::ExitCode;

use clap::Parser;

fn main() -> ExitCode {
    pedcast::engine::heap::reexec_with_huge_pages();
    let cli = pedcast::config::Cli::parse();
    match pedcast::cli::execute(cli) {
        Ok(code) => ExitCode::from(code),
        Err(e) => {
            eprintln!("pedcast: error: {e:#}");
            ExitCode::from(2)
        }
    }
}
