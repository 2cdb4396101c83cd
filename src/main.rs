fn main() -> std::process::ExitCode {
    clmarl::app::main()
}
