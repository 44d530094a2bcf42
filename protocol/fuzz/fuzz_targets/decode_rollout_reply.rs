#![no_main]
use libfuzzer_sys::fuzz_target;
use sentinel_protocol::{decode, encode, RolloutReply};

fuzz_target!(|data: &[u8]| {
    // Anything the strict decoder accepts must satisfy the sender-side invariants too.
    if let Ok(message) = decode::<RolloutReply>(data) {
        encode(&message).expect("a decoded message re-encodes");
    }
});
