//! [`HealthCounters`]: what a service counts (received, rejected with the reason, published,
//! its own counters and gauges, its publishers' matching) and the health message made of it.

use lfd_msg::Header;
use lfd_msg::health::{Health, Rejection, ServiceState, clip_reason, matched_counter};
use lfd_msg::wall_clock_ns;
use std::collections::{BTreeMap, VecDeque};
use std::sync::{Arc, Mutex};
use std::time::Instant;

use crate::endpoints::PublisherInner;

#[derive(Debug)]
struct HealthState {
    state: ServiceState,
    received: u64,
    rejected: u64,
    published: u64,
    rejected_by_key: BTreeMap<String, u64>,
    recent: VecDeque<Rejection>,
    counters: BTreeMap<String, f64>,
}

/// The counters behind a service's health messages, shared by its endpoints.
#[derive(Debug, Clone)]
pub struct HealthCounters {
    inner: Arc<Mutex<HealthState>>,
    started: Instant,
    /// The service's publishers, whose matching status the health messages report.
    pub(crate) publishers: Arc<Mutex<Vec<std::sync::Weak<PublisherInner>>>>,
    prefix_len: usize,
}

impl HealthCounters {
    pub(crate) fn new(prefix: &str) -> Self {
        HealthCounters {
            publishers: Arc::new(Mutex::new(Vec::new())),
            prefix_len: prefix.len() + 1,
            inner: Arc::new(Mutex::new(HealthState {
                state: ServiceState::Starting,
                received: 0,
                rejected: 0,
                published: 0,
                rejected_by_key: BTreeMap::new(),
                recent: VecDeque::new(),
                counters: BTreeMap::new(),
            })),
            started: Instant::now(),
        }
    }

    fn lock(&self) -> std::sync::MutexGuard<'_, HealthState> {
        // A panicking holder cannot leave the counters inconsistent: keep using them.
        self.inner.lock().unwrap_or_else(|p| p.into_inner())
    }

    /// One accepted message.
    pub fn received(&self) {
        self.lock().received += 1;
    }

    /// One published message.
    pub fn published(&self) {
        self.lock().published += 1;
    }

    /// One rejected input on `key`, with the reason (also logged as a warning).
    pub fn reject(&self, key: &str, reason: &str) {
        tracing::warn!(key, reason, "rejected");
        let mut h = self.lock();
        h.rejected += 1;
        let n = h.rejected_by_key.len();
        // Bound the map: a flood of distinct keys is folded into one entry.
        let slot = if n < lfd_msg::health::MAX_COUNTERS - 1 || h.rejected_by_key.contains_key(key) {
            key.to_owned()
        } else {
            "(other keys)".to_owned()
        };
        *h.rejected_by_key.entry(slot).or_insert(0) += 1;
        if h.recent.len() == lfd_msg::health::MAX_RECENT_REJECTIONS {
            h.recent.pop_front();
        }
        h.recent.push_back(Rejection {
            key: clip_reason(key),
            reason: clip_reason(reason),
            wall_ns: wall_clock_ns(),
        });
    }

    /// Sets a service-specific counter or gauge.
    pub fn set(&self, name: &str, value: f64) {
        let mut h = self.lock();
        if h.counters.len() < lfd_msg::health::MAX_COUNTERS || h.counters.contains_key(name) {
            h.counters
                .insert(name.to_owned(), if value.is_finite() { value } else { 0.0 });
        }
    }

    /// Adds `by` to a service-specific counter.
    pub fn add(&self, name: &str, by: f64) {
        let mut h = self.lock();
        if h.counters.len() < lfd_msg::health::MAX_COUNTERS || h.counters.contains_key(name) {
            *h.counters.entry(name.to_owned()).or_insert(0.0) += by;
        }
    }

    /// Refreshes the `matched/KEY` counters from the publishers' matching status.
    pub(crate) async fn update_matching(&self) {
        let publishers: Vec<Arc<PublisherInner>> = {
            let mut list = self.publishers.lock().unwrap_or_else(|p| p.into_inner());
            list.retain(|w| w.strong_count() > 0);
            list.iter().filter_map(|w| w.upgrade()).collect()
        };
        for p in publishers {
            let matched = p
                .publisher
                .matching_status()
                .await
                .map(|s| s.matching())
                .unwrap_or(false);
            let below = p.key.get(self.prefix_len..).unwrap_or(&p.key);
            if !below.starts_with("health/") {
                self.set(&matched_counter(below), f64::from(u8::from(matched)));
            }
        }
    }

    /// Sets the life-cycle state.
    pub fn set_state(&self, state: ServiceState) {
        self.lock().state = state;
    }

    /// Messages rejected so far.
    pub fn rejected_count(&self) -> u64 {
        self.lock().rejected
    }

    /// The health message for `service` now.
    pub fn snapshot(&self, header: Header, service: &str) -> Health {
        let h = self.lock();
        Health {
            header,
            service: service.to_owned(),
            state: h.state,
            uptime_secs: self.started.elapsed().as_secs_f64(),
            received: h.received,
            rejected: h.rejected,
            published: h.published,
            rejected_by_key: h.rejected_by_key.clone(),
            recent_rejections: h.recent.iter().cloned().collect(),
            counters: h.counters.clone(),
        }
    }
}
