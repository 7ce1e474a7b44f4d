//! The `uga` command line: parses arguments (one file per command in `cli/`), calls the
//! library, reports. Exit codes: 0 done, 1 failed while working, 2 bad input, 130 interrupted.

mod cli;

use std::process::ExitCode;

use clap::Parser;

fn main() -> ExitCode {
    cli::end_quietly_on_closed_pipe();
    let args = cli::Cli::parse();
    uga::env::python::set_notice_handler(|m| eprintln!("uga: {m}"));
    match cli::run(args) {
        Ok(code) => code,
        Err(e) => {
            eprintln!("error: {e:#}");
            // 2 for bad input of any kind, 1 for a failure while working.
            let bad_input = e.downcast_ref::<uga::Error>().is_some_and(uga::Error::is_bad_input);
            ExitCode::from(if bad_input { 2 } else { 1 })
        }
    }
}
