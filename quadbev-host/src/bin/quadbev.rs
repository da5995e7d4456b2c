//! The `quadbev` command line: parse, call into `quadbev_host`, print.
fn main() {
    eprintln!("quadbev: no subcommands yet");
    std::process::exit(2);
}
