//! Bad input for the services' subscribers (issue #14): the classes of malformed, invalid,
//! replayed and stale payloads that every subscriber must reject, made from one valid message
//! of a topic ([`Cases`]), and [`flood`], which sends them one at a time and checks that each
//! is rejected, counted on the service's health topic and explained there, and that the valid
//! messages around them are taken.

use crate::{Fifo, TIMEOUT, TestBus, next_msg};
use lfd_msg::Message;
use lfd_msg::health::Health;
use lfd_msg::topics;
use serde::Serialize;
use serde_cbor::Value;
use std::collections::BTreeMap;
use std::time::Instant;

/// One bad input.
#[derive(Debug, Clone)]
pub struct Case {
    /// The class (e.g. `truncated CBOR`).
    pub class: String,
    /// Valid payloads sent first, each to be accepted (e.g. the original of a replay).
    pub prelude: Vec<Vec<u8>>,
    /// The bad payload.
    pub bytes: Vec<u8>,
    /// The rejection's reason contains one of these.
    pub expect: Vec<&'static str>,
}

/// What one bad input gave: the reason the service logged.
#[derive(Debug, Clone)]
pub struct Row {
    /// The service.
    pub service: String,
    /// The key below the prefix.
    pub key: String,
    /// The class of the input.
    pub class: String,
    /// The service's reason.
    pub reason: String,
}

/// Prints rows as a Markdown table (shown with `--nocapture`).
pub fn print_rows(rows: &[Row]) {
    eprintln!("| service | key | input | rejection reason |");
    eprintln!("| --- | --- | --- | --- |");
    for r in rows {
        let reason: String = r.reason.chars().take(110).collect();
        eprintln!(
            "| {} | `{}` | {} | {} |",
            r.service,
            r.key,
            r.class,
            reason.replace('|', "\\|")
        );
    }
}

/// The CBOR value of a message.
pub fn value<T: Serialize>(msg: &T) -> Value {
    serde_cbor::value::to_value(msg).expect("a message as a CBOR value")
}

/// The CBOR bytes of a value.
pub fn cbor(v: &Value) -> Vec<u8> {
    serde_cbor::to_vec(v).expect("CBOR bytes")
}

/// The field `name` of the map `v`; panics if there is none.
pub fn field<'a>(v: &'a mut Value, name: &str) -> &'a mut Value {
    let Value::Map(m) = v else {
        panic!("not a map: {v:?}")
    };
    m.get_mut(&Value::Text(name.into()))
        .unwrap_or_else(|| panic!("no field `{name}`"))
}

/// The value at a path of field names and array indices (`"q_rad/0"`).
pub fn at<'a>(v: &'a mut Value, path: &str) -> &'a mut Value {
    path.split('/')
        .fold(v, |v, part| match part.parse::<usize>() {
            Ok(i) => match v {
                Value::Array(a) => &mut a[i],
                other => panic!("not an array at `{part}`: {other:?}"),
            },
            Err(_) => field(v, part),
        })
}

/// A tiny deterministic generator of bytes (no state shared with other tests).
fn noise(n: usize, seed: u64) -> Vec<u8> {
    let mut x = seed.wrapping_mul(0x9e37_79b9_7f4a_7c15) | 1;
    (0..n)
        .map(|_| {
            x ^= x << 13;
            x ^= x >> 7;
            x ^= x << 17;
            (x >> 24) as u8
        })
        .collect()
}

/// The cases of one topic, made from one valid message. Every valid payload it makes gets the
/// next sequence number and a later stamp (the services reject repeated sequence numbers and
/// older stamps from one source).
#[derive(Debug)]
pub struct Cases {
    base: Value,
    seq: u64,
    stamp_ns: u64,
    stamp_step_ns: u64,
    cases: Vec<Case>,
}

impl Cases {
    /// Cases from `valid` (its header's source is kept; its seq and stamp are the first).
    pub fn new<T: Message>(valid: &T) -> Cases {
        valid.validate().expect("the base message is valid");
        Cases {
            base: value(valid),
            seq: valid.header().seq,
            stamp_ns: valid.header().stamp_ns,
            stamp_step_ns: 1_000_000,
            cases: Vec::new(),
        }
    }

    /// A valid payload with the next sequence number and stamp, changed by `edit`.
    pub fn next_value(&mut self, edit: impl FnOnce(&mut Value)) -> Value {
        let mut v = self.base.clone();
        *at(&mut v, "header/seq") = Value::Integer(self.seq.into());
        *at(&mut v, "header/stamp_ns") = Value::Integer(self.stamp_ns.into());
        self.seq += 1;
        self.stamp_ns += self.stamp_step_ns;
        edit(&mut v);
        v
    }

    /// [`Self::next_value`] as bytes.
    pub fn next_bytes(&mut self, edit: impl FnOnce(&mut Value)) -> Vec<u8> {
        cbor(&self.next_value(edit))
    }

    /// Adds a case.
    pub fn push(
        &mut self,
        class: &str,
        prelude: Vec<Vec<u8>>,
        bytes: Vec<u8>,
        expect: &[&'static str],
    ) -> &mut Self {
        self.cases.push(Case {
            class: class.into(),
            prelude,
            bytes,
            expect: expect.to_vec(),
        });
        self
    }

    /// Adds a case: the next valid message changed by `edit`.
    pub fn edited(
        &mut self,
        class: &str,
        edit: impl FnOnce(&mut Value),
        expect: &[&'static str],
    ) -> &mut Self {
        let bytes = self.next_bytes(edit);
        self.push(class, Vec::new(), bytes, expect)
    }

    /// The classes every subscriber rejects whatever its type: random bytes, empty, malformed,
    /// truncated, trailing bytes, deep nesting, a length bomb, more than 64 MiB, another
    /// message type, a missing field, a field of the wrong type, an unknown schema version, a
    /// source name with key-expression characters, a replayed sequence number, a stale stamp;
    /// and, given the path of a float field, NaN and both infinities there, and given an
    /// array field, one element too few.
    pub fn generic(&mut self, float: Option<&str>, array: Option<&str>) -> &mut Self {
        const DECODE: &[&str] = &["cannot decode"];
        self.push("random bytes", vec![], noise(96, 14), DECODE);
        self.push("empty payload", vec![], Vec::new(), DECODE);
        // A map of one entry whose key has a reserved additional-information value (28).
        self.push("malformed CBOR", vec![], vec![0xa1, 0x1c, 0x00], DECODE);
        let whole = self.next_bytes(|_| {});
        self.push(
            "truncated CBOR",
            vec![],
            whole[..whole.len() / 2].to_vec(),
            DECODE,
        );
        let mut trailing = self.next_bytes(|_| {});
        trailing.push(0xf6);
        self.push("trailing bytes", vec![], trailing, DECODE);
        // 100 000 nested one-element arrays.
        let mut deep = vec![0x81; 100_000];
        deep.push(0x00);
        self.push("deeply nested CBOR", vec![], deep, DECODE);
        // An array header claiming 2^60 elements, with none following.
        self.push(
            "length bomb (array of 2^60)",
            vec![],
            vec![0x9b, 0x10, 0, 0, 0, 0, 0, 0, 0],
            DECODE,
        );
        self.push(
            "absurd size (64 MiB + 1 byte)",
            vec![],
            vec![0u8; lfd_msg::codec::MAX_MESSAGE_BYTES + 1],
            &["larger than"],
        );
        let other = lfd_msg::health::Health {
            header: lfd_msg::Header::new("flood", 0, 1, lfd_msg::ClockKind::Wall),
            service: "flood".into(),
            state: lfd_msg::health::ServiceState::Running,
            uptime_secs: 1.0,
            received: 0,
            rejected: 0,
            published: 0,
            rejected_by_key: BTreeMap::new(),
            recent_rejections: Vec::new(),
            counters: BTreeMap::new(),
        };
        self.push(
            "another message type (Health)",
            vec![],
            cbor(&value(&other)),
            DECODE,
        );
        self.edited(
            "missing field (header)",
            |v| {
                if let Value::Map(m) = v {
                    m.remove(&Value::Text("header".into()));
                }
            },
            &["missing field"],
        );
        self.edited(
            "wrong field type (seq as text)",
            |v| *at(v, "header/seq") = Value::Text("seven".into()),
            DECODE,
        );
        self.edited(
            "unknown schema version (2)",
            |v| *at(v, "header/schema") = Value::Integer(2),
            &["schema version 2"],
        );
        self.edited(
            "source with key characters (`a/*`)",
            |v| *at(v, "header/source") = Value::Text("a/*".into()),
            &["source"],
        );
        if let Some(path) = float {
            for (class, x) in [
                ("NaN", f64::NAN),
                ("+infinity", f64::INFINITY),
                ("-infinity", f64::NEG_INFINITY),
            ] {
                let class = format!("{class} in `{path}`");
                self.edited(
                    &class,
                    |v| *at(v, path) = Value::Float(x),
                    &["not a finite", "is NaN", "is inf", "is -inf"],
                );
            }
        }
        if let Some(path) = array {
            let class = format!("one element too few in `{path}`");
            self.edited(
                &class,
                |v| match at(v, path) {
                    Value::Array(a) if !a.is_empty() => {
                        a.pop();
                    }
                    other => panic!("`{path}` is not a non-empty array: {other:?}"),
                },
                &["length", "takes", "values"],
            );
        }
        let original = self.next_bytes(|_| {});
        self.push(
            "replayed sequence number (the same message twice)",
            vec![original.clone()],
            original,
            &["replayed"],
        );
        let first = self.next_value(|_| {});
        let mut older = self.next_value(|_| {});
        let Value::Integer(stamp) = *at(&mut first.clone(), "header/stamp_ns") else {
            unreachable!("stamps are integers")
        };
        *at(&mut older, "header/stamp_ns") = Value::Integer(stamp - 1);
        self.push(
            "stale stamp (newer seq, older stamp)",
            vec![cbor(&first)],
            cbor(&older),
            &["stale"],
        );
        self
    }

    /// Drops the cases that need a valid message first (the replayed and the stale one): for
    /// subscribers that keep no order (a recorder) or whose valid input has side effects the
    /// test cannot count (queries).
    pub fn without_sequence_cases(&mut self) -> &mut Self {
        self.cases.retain(|c| c.prelude.is_empty());
        self
    }

    /// The cases made so far.
    pub fn build(&mut self) -> Vec<Case> {
        std::mem::take(&mut self.cases)
    }
}

/// The newest health message of `service`, at most [`TIMEOUT`] away.
async fn health_where(
    sub: &Fifo,
    service: &str,
    what: &str,
    mut ok: impl FnMut(&Health) -> bool,
) -> Health {
    let deadline = Instant::now() + TIMEOUT;
    loop {
        let h = next_msg::<Health>(sub, deadline.saturating_duration_since(Instant::now()))
            .await
            .unwrap_or_else(|| panic!("{service}: no health message with {what} in {TIMEOUT:?}"));
        if ok(&h) {
            return h;
        }
    }
}

/// Sends each case to `service` on `key` (below the prefix), one at a time, and checks that
/// its prelude is accepted and the bad payload is rejected exactly once, on `key`, with a
/// reason containing one of the case's words; returns the reasons. The service must be
/// running and subscribed to `key`.
pub async fn flood(bus: &TestBus, service: &str, key: &str, cases: &[Case]) -> Vec<Row> {
    flood_poked(bus, service, key, cases, || async {}).await
}

/// [`flood`] for a service that takes in `key` only when something else arrives (e.g.
/// lfd-policy reads `sim/episode` when a robot state comes): `poke` sends that something after
/// each case.
pub async fn flood_poked<F, Fut>(
    bus: &TestBus,
    service: &str,
    key: &str,
    cases: &[Case],
    mut poke: F,
) -> Vec<Row>
where
    F: FnMut() -> Fut,
    Fut: std::future::Future<Output = ()>,
{
    let full = format!("{}/{key}", bus.prefix);
    let health = bus.subscribe(&bus.key(topics::HEALTH, &[service])).await;
    let publisher = bus.matched_publisher(&full, TIMEOUT).await;
    let mut last = health_where(&health, service, "any content", |_| true).await;
    let mut rows = Vec::new();
    for c in cases {
        for p in &c.prelude {
            publisher.put(p.clone()).await.expect("a put");
        }
        publisher.put(c.bytes.clone()).await.expect("a put");
        poke().await;
        let rejected = last.rejected + 1;
        let received = last.received + c.prelude.len() as u64;
        let what = format!("the rejection of `{}` on {key}", c.class);
        let h = health_where(&health, service, &what, |h| {
            h.rejected >= rejected && h.received >= received
        })
        .await;
        assert_eq!(
            h.rejected, rejected,
            "{service}, {key}, {}: one rejection expected (the prelude taken): {:?}",
            c.class, h.recent_rejections
        );
        let r = h.recent_rejections.last().expect("a recent rejection");
        assert_eq!(r.key, full, "{service}, {}: {r:?}", c.class);
        assert!(
            c.expect.iter().any(|e| r.reason.contains(e)),
            "{service}, {key}, {}: the reason `{}` says none of {:?}",
            c.class,
            r.reason,
            c.expect
        );
        rows.push(Row {
            service: service.into(),
            key: key.into(),
            class: c.class.clone(),
            reason: r.reason.clone(),
        });
        last = h;
    }
    assert!(
        bus.wait_alive(service, TIMEOUT).await,
        "{service} is not alive after the bad input"
    );
    rows
}

/// Sends each payload as a query on `key` (below the prefix) of `service`: each is refused
/// with an error reply containing one of the case's words and counted on the health topic.
pub async fn flood_query<R: Message + std::fmt::Debug>(
    bus: &TestBus,
    service: &str,
    key: &str,
    cases: &[Case],
) -> Vec<Row> {
    let full = format!("{}/{key}", bus.prefix);
    let health = bus.subscribe(&bus.key(topics::HEALTH, &[service])).await;
    let mut last = health_where(&health, service, "any content", |_| true).await;
    let mut rows = Vec::new();
    for c in cases {
        let reason = match bus.query::<R>(&full, c.bytes.clone()).await {
            Ok(r) => panic!("{service}, {key}, {}: answered {r:?}", c.class),
            Err(e) => e,
        };
        assert!(
            c.expect.iter().any(|e| reason.contains(e)),
            "{service}, {key}, {}: the reply `{reason}` says none of {:?}",
            c.class,
            c.expect
        );
        let rejected = last.rejected + 1;
        let what = format!("the refusal of `{}` on {key}", c.class);
        let h = health_where(&health, service, &what, |h| h.rejected >= rejected).await;
        assert_eq!(h.rejected, rejected, "{service}, {key}, {}", c.class);
        rows.push(Row {
            service: service.into(),
            key: key.into(),
            class: format!("query: {}", c.class),
            reason,
        });
        last = h;
    }
    rows
}
