#![no_main]
use libfuzzer_sys::fuzz_target;
use sentinel_protocol::{ModelBundle, TrainerKey, TrustedKeys, VerifyPolicy};

fuzz_target!(|data: &[u8]| {
    let trusted = TrustedKeys::new([TrainerKey::from_seed([9; 32]).public_key()]);
    if let Ok(bundle) = ModelBundle::from_bytes(data) {
        let _ = bundle.unverified_manifest();
        let _ = bundle.verify(&trusted, &VerifyPolicy::default());
    }
});
