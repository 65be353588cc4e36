//! The `swindepth` command line: parse, dispatch (everything is in the library's `cli/`).

fn main() -> std::process::ExitCode {
    // burn puts the tensors it loads without being told a device (the optimiser state of a
    // checkpoint) on its default device, which in a GPU build is a GPU: make it the CPU, whatever
    // the build, so that a run on Flex never opens a GPU; the training step moves that state to
    // the parameters' device.
    if std::env::var_os("BURN_DEVICE").is_none() {
        // SAFETY: no other thread exists yet.
        unsafe { std::env::set_var("BURN_DEVICE", "flex") };
    }
    swindepth::cli::run()
}
