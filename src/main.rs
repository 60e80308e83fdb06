/// mimalloc instead of the system allocator: a training step frees and allocates buffers of
/// hundreds of KiB each time, which glibc's malloc returns to the OS and faults in again
/// (benches/README.md measured it).
#[global_allocator]
static ALLOCATOR: mimalloc::MiMalloc = mimalloc::MiMalloc;

fn main() -> std::process::ExitCode {
    flywheel::cli::main()
}
