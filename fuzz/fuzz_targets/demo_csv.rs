//! Fuzzes the demonstration CSV loader: any bytes must give Ok or Err, never a panic.
#![no_main]
use libfuzzer_sys::fuzz_target;

fuzz_target!(|data: &[u8]| {
    if let Ok(text) = std::str::from_utf8(data) {
        let names = vec!["j1".to_owned(), "j2".to_owned()];
        let _ = taskseq_core::demos::file::parse_demonstration(text, std::path::Path::new("fuzz.csv"), &names);
        let _ = taskseq_core::demos::file::parse_table(text, std::path::Path::new("fuzz.csv"));
    }
});
