//! `lfd_msg::decode::<T>` for the 17 message types of the contract, the type picked by the
//! first byte (see `lfd_fuzz::MESSAGE_TYPES`).
#![no_main]

libfuzzer_sys::fuzz_target!(|data: &[u8]| lfd_fuzz::message(data));
