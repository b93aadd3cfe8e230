//! The `medsurf` command-line tool; see `medsurf --help`.
fn main() -> std::process::ExitCode {
    medsurf::cli::main()
}
