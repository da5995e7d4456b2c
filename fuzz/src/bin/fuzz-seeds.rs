//! Writes the seed corpora of every fuzz target into `fuzz/corpus/<target>/` (the committed
//! corpora are this program's output): `cargo run --release -p quadbev-fuzz --bin fuzz-seeds`.

use std::path::Path;
use std::process::ExitCode;

fn main() -> ExitCode {
    match write(
        Path::new(env!("CARGO_MANIFEST_DIR"))
            .join("corpus")
            .as_path(),
    ) {
        Ok(n) => {
            println!("wrote {n} seed files");
            ExitCode::SUCCESS
        }
        Err(e) => {
            eprintln!("fuzz-seeds: error: {e}");
            ExitCode::FAILURE
        }
    }
}

fn write(root: &Path) -> quadbev_host::Result<usize> {
    let all = quadbev_fuzz::seeds::all()?;
    let mut n = 0;
    for (target, seeds) in all {
        let dir = root.join(target);
        let files: Vec<(std::path::PathBuf, Vec<u8>)> = seeds
            .into_iter()
            .map(|(name, bytes)| (dir.join(name), bytes))
            .collect();
        std::fs::create_dir_all(&dir).map_err(|e| quadbev_host::Error::io(&dir, e))?;
        let refs: Vec<(&Path, &[u8])> = files
            .iter()
            .map(|(p, b)| (p.as_path(), b.as_slice()))
            .collect();
        quadbev_host::write_files_atomically(&refs)?;
        for (p, b) in &files {
            println!(
                "{:>9} bytes  {}",
                b.len(),
                p.strip_prefix(root).unwrap_or(p).display()
            );
        }
        n += files.len();
    }
    Ok(n)
}
