//! The `swindepth` command line: parse, dispatch (everything else is in `cli/`).

mod cli;

fn main() -> std::process::ExitCode {
    cli::run()
}
