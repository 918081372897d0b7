//! Replayed and stale messages: [`Freshness`], the newest header a subscriber accepted from
//! each source on each key, the trackers a source's liveliness tells to forget it, and the
//! decoding and checking of one sample (contract section 9).

use lfd_msg::{ClockKind, Header, Message};
use std::sync::{Arc, Mutex};
use zenoh::sample::Sample;

use crate::endpoints::{Incoming, Received};
use crate::health::HealthCounters;

/// Most (key, source) pairs a subscriber keeps the newest header of (a flood of made-up
/// sources cannot grow it further; the oldest entries are forgotten).
pub const MAX_TRACKED_SOURCES: usize = 1024;

#[derive(Debug, Clone, Copy)]
struct LastAccepted {
    seq: u64,
    stamp_ns: u64,
    clock: ClockKind,
    order: u64,
}

/// The newest header a subscriber accepted from each source on each key: what tells a
/// replayed, duplicated or stale message from a new one (contract section 9).
///
/// A message from `source` on `key` is accepted when its `seq` is above the last accepted
/// one's and its stamp is not older on the same clock. Two cases start the source over: its
/// liveliness token `alive/{source}` went away (the process stopped or was killed; every
/// service's subscribers forget it), or its `seq` is 0 after a higher one (a restarted
/// publisher that was not seen going).
#[derive(Debug, Default)]
pub struct Freshness {
    last: std::collections::HashMap<(String, String), LastAccepted>,
    next_order: u64,
}

impl Freshness {
    /// Checks `header` received on `key`; `Ok(true)` for the first message of its source (or
    /// of a restarted source), `Ok(false)` for a newer one, `Err(reason)` for a replayed,
    /// duplicated or stale one. Accepted headers become the newest.
    pub fn check(&mut self, key: &str, header: &Header) -> Result<bool, String> {
        let id = (key.to_owned(), header.source.clone());
        let order = self.next_order;
        self.next_order += 1;
        let new = LastAccepted {
            seq: header.seq,
            stamp_ns: header.stamp_ns,
            clock: header.clock,
            order,
        };
        let Some(last) = self.last.get(&id).copied() else {
            if self.last.len() >= MAX_TRACKED_SOURCES
                && let Some(oldest) = self
                    .last
                    .iter()
                    .min_by_key(|(_, l)| l.order)
                    .map(|(k, _)| k.clone())
            {
                self.last.remove(&oldest);
            }
            self.last.insert(id, new);
            return Ok(true);
        };
        if header.seq == 0 && last.seq > 0 {
            self.last.insert(id, new);
            return Ok(true);
        }
        if header.seq <= last.seq {
            return Err(format!(
                "replayed or duplicated: seq {} from `{}` is not above the last accepted seq {} \
                 (a publisher numbers its messages on a key +1 from 0)",
                header.seq, header.source, last.seq
            ));
        }
        if header.clock != last.clock {
            return Err(format!(
                "clock changed: `{}` sent seq {} on the {} clock after messages on the {} clock",
                header.source,
                header.seq,
                clock_name(header.clock),
                clock_name(last.clock)
            ));
        }
        if header.stamp_ns < last.stamp_ns {
            return Err(format!(
                "stale: stamped {} ns ({} clock), older than the last accepted from `{}` \
                 ({} ns, seq {})",
                header.stamp_ns,
                clock_name(header.clock),
                header.source,
                last.stamp_ns,
                last.seq
            ));
        }
        self.last.insert(id, new);
        Ok(false)
    }

    /// Forgets every message of `source` (its liveliness token went away).
    pub fn forget_source(&mut self, source: &str) {
        self.last.retain(|(_, s), _| s != source);
    }
}

fn clock_name(clock: ClockKind) -> &'static str {
    match clock {
        ClockKind::Sim => "sim",
        ClockKind::Wall => "wall",
    }
}

/// The freshness trackers of a service's subscribers, told when a source's liveliness token
/// goes away.
#[derive(Debug, Clone, Default)]
pub(crate) struct Trackers(Arc<Mutex<Vec<std::sync::Weak<Mutex<Freshness>>>>>);

impl Trackers {
    pub(crate) fn add(&self) -> Arc<Mutex<Freshness>> {
        let t = Arc::new(Mutex::new(Freshness::default()));
        let mut list = self.0.lock().unwrap_or_else(|p| p.into_inner());
        list.retain(|w| w.strong_count() > 0);
        list.push(Arc::downgrade(&t));
        t
    }

    pub(crate) fn forget_source(&self, source: &str) {
        let list = self.0.lock().unwrap_or_else(|p| p.into_inner());
        for t in list.iter().filter_map(|w| w.upgrade()) {
            t.lock()
                .unwrap_or_else(|p| p.into_inner())
                .forget_source(source);
        }
    }
}

/// Decodes, validates and checks the freshness of one sample: the message, or the rejection
/// counted on `health` (with its reason, logged).
pub(crate) fn accept_sample<T: Message>(
    sample: &Sample,
    health: &HealthCounters,
    freshness: &Mutex<Freshness>,
) -> Option<Received<T>> {
    match check_sample(sample, health, freshness) {
        Incoming::Valid(r) => Some(r),
        Incoming::Invalid { .. } | Incoming::Stale => None,
    }
}

/// As [`accept_sample`], with the payload and the reason of a sample that does not decode or
/// validate.
pub(crate) fn check_sample<T: Message>(
    sample: &Sample,
    health: &HealthCounters,
    freshness: &Mutex<Freshness>,
) -> Incoming<T> {
    let key = sample.key_expr().as_str().to_owned();
    let payload = sample.payload().to_bytes();
    match lfd_msg::decode::<T>(&payload) {
        Ok(msg) => match fresh(key, msg, health, freshness) {
            Some(r) => Incoming::Valid(r),
            None => Incoming::Stale,
        },
        Err(e) => {
            let reason = e.to_string();
            health.reject(&key, &reason);
            Incoming::Invalid {
                key,
                payload: payload.into_owned(),
                reason,
            }
        }
    }
}

/// The freshness check of a decoded message (replays, stale stamps, clock changes).
fn fresh<T: Message>(
    key: String,
    msg: T,
    health: &HealthCounters,
    freshness: &Mutex<Freshness>,
) -> Option<Received<T>> {
    let checked = freshness
        .lock()
        .unwrap_or_else(|p| p.into_inner())
        .check(&key, msg.header());
    match checked {
        Ok(first) => {
            health.received();
            Some(Received {
                key,
                msg,
                first_from_source: first,
            })
        }
        Err(reason) => {
            health.reject(&key, &reason);
            None
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn h(source: &str, seq: u64, stamp_ns: u64) -> Header {
        Header::new(source, seq, stamp_ns, ClockKind::Sim)
    }

    #[test]
    fn newer_messages_pass_and_replayed_or_stale_ones_are_refused_with_the_reason() {
        let mut f = Freshness::default();
        assert_eq!(
            f.check("k", &h("sim", 5, 100)),
            Ok(true),
            "first of its source"
        );
        assert_eq!(
            f.check("k", &h("sim", 6, 100)),
            Ok(false),
            "same stamp, newer seq"
        );
        assert_eq!(f.check("k", &h("sim", 9, 200)), Ok(false), "a gap is fine");
        let e = f.check("k", &h("sim", 9, 200)).unwrap_err();
        assert!(e.contains("replayed") && e.contains("seq 9"), "{e}");
        let e = f.check("k", &h("sim", 7, 300)).unwrap_err();
        assert!(
            e.contains("replayed") && e.contains("last accepted seq 9"),
            "{e}"
        );
        let e = f.check("k", &h("sim", 10, 150)).unwrap_err();
        assert!(e.contains("stale") && e.contains("150"), "{e}");
        let e = f
            .check("k", &Header::new("sim", 11, 400, ClockKind::Wall))
            .unwrap_err();
        assert!(e.contains("clock changed"), "{e}");
        // Refused messages changed nothing: seq 10 stamped 200 is still new.
        assert_eq!(f.check("k", &h("sim", 10, 200)), Ok(false));
        // Other keys and other sources are tracked apart.
        assert_eq!(f.check("other", &h("sim", 0, 0)), Ok(true));
        assert_eq!(f.check("k", &h("policy", 0, 0)), Ok(true));
    }

    #[test]
    fn a_restarted_source_starts_over_by_seq_0_or_by_its_liveliness() {
        let mut f = Freshness::default();
        assert_eq!(f.check("k", &h("sim", 40, 1_000)), Ok(true));
        // A restarted simulator: seq and clock from 0 again.
        assert_eq!(f.check("k", &h("sim", 0, 0)), Ok(true));
        assert_eq!(f.check("k", &h("sim", 1, 20)), Ok(false));
        // Seq 0 twice is a duplicate, not a restart.
        let mut g = Freshness::default();
        assert_eq!(g.check("k", &h("x", 0, 5)), Ok(true));
        assert!(g.check("k", &h("x", 0, 5)).is_err());
        // Its token went away: anything from it is new again.
        f.forget_source("sim");
        assert_eq!(f.check("k", &h("sim", 1, 20)), Ok(true));
        assert_eq!(f.check("k", &h("other", 3, 1)), Ok(true));
        f.forget_source("sim");
        assert!(f.check("k", &h("other", 3, 1)).is_err(), "others are kept");
    }

    #[test]
    fn a_flood_of_sources_is_bounded() {
        let mut f = Freshness::default();
        for i in 0..(MAX_TRACKED_SOURCES as u64 + 50) {
            assert_eq!(f.check("k", &h(&format!("s{i}"), 1, 1)), Ok(true));
        }
        assert_eq!(f.last.len(), MAX_TRACKED_SOURCES);
        // The oldest were forgotten, the newest kept.
        assert_eq!(f.check("k", &h("s0", 1, 1)), Ok(true));
        let newest = format!("s{}", MAX_TRACKED_SOURCES as u64 + 49);
        assert!(f.check("k", &h(&newest, 1, 1)).is_err());
    }
}
