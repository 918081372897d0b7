//! Camera frames between processes of one machine through zenoh's shared memory, the network
//! path kept: `lfd-sim --scene peg-in-hole --realtime` publishes its frames; a session of this
//! process with shared memory on receives them mapped from the simulator's pool, a second one
//! with it off receives the same bytes over the socket (deploy/CONTRACT.md, "Shared memory").

use lfd_bus::SharedMemory;
use lfd_msg::camera::Frame;
use lfd_msg::topics;
use lfd_tests::TestBus;
use std::collections::BTreeMap;
use std::time::Duration;

const TIMEOUT: Duration = Duration::from_secs(60);
const FRAMES: usize = 12;

type Received = BTreeMap<u64, (Vec<u8>, bool)>;

async fn collect(
    sub: &zenoh::pubsub::Subscriber<zenoh::handlers::FifoChannelHandler<zenoh::sample::Sample>>,
) -> Received {
    let mut out = Received::new();
    while out.len() < FRAMES {
        let sample = tokio::time::timeout(TIMEOUT, sub.recv_async())
            .await
            .expect("a frame within the timeout")
            .expect("the frame subscriber");
        let payload = sample.payload();
        let via_shm = payload.as_shm().is_some();
        let bytes = payload.to_bytes().into_owned();
        let frame: Frame = lfd_msg::decode(&bytes).expect("a valid frame");
        assert_eq!((frame.width, frame.height), (320, 240));
        out.insert(frame.header.seq, (bytes, via_shm));
    }
    out
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn frames_come_through_shared_memory_locally_and_as_the_same_bytes_over_the_socket() {
    let allowed = lfd_bus::shared_memory_allowed();
    let bus = TestBus::open_with_shared_memory("shm_frames", SharedMemory::On).await;
    let off_args = lfd_bus::BusArgs {
        shared_memory: SharedMemory::Off,
        ..lfd_bus::BusArgs::loopback(&[], &[&bus.endpoint])
    };
    let off = lfd_bus::open_async(&off_args)
        .await
        .expect("the session without shared memory");
    let key = bus.key(topics::CAMERA_FRAME, &["cam1"]);
    let on_sub = bus.subscribe(&key).await;
    let off_sub = off
        .declare_subscriber(&key)
        .await
        .expect("the socket subscriber");
    // The simulator decides itself (`--shared-memory auto`, the services' default).
    let _sim = bus
        .start("sim", "lfd-sim", &["--scene", "peg-in-hole", "--realtime"])
        .await;
    let (on, off) = tokio::join!(collect(&on_sub), collect(&off_sub));
    assert!(
        off.values().all(|(_, shm)| !shm),
        "a session with shared memory off got a mapped frame"
    );
    match allowed {
        // zenoh creates the simulator's pool when its first large message goes out, which
        // meanwhile takes the socket; from the first mapped frame on, every frame is mapped.
        Ok(()) => {
            let first = on
                .iter()
                .find(|(_, v)| v.1)
                .map(|(k, _)| *k)
                .expect("no frame came through shared memory");
            let late: Vec<u64> = on
                .iter()
                .filter(|(k, v)| **k > first && !v.1)
                .map(|(k, _)| *k)
                .collect();
            assert!(
                late.is_empty() && on.keys().filter(|k| **k < first).count() <= 2,
                "the first mapped frame is {first} of {:?}; over the socket after it: {late:?}",
                on.keys().collect::<Vec<_>>()
            );
        }
        // The simulator's `auto` keeps it off here: the frames still arrive, over the socket.
        Err(why) => {
            eprintln!("shared memory not allowed in this process ({why}): path not checked");
            assert!(on.values().all(|(_, shm)| !shm));
        }
    }
    let common: Vec<u64> = on.keys().filter(|k| off.contains_key(k)).copied().collect();
    assert!(
        !common.is_empty(),
        "no frame seen by both sessions: {:?} / {:?}",
        on.keys().collect::<Vec<_>>(),
        off.keys().collect::<Vec<_>>()
    );
    for seq in common {
        assert!(
            on[&seq].0 == off[&seq].0,
            "frame {seq}: the bytes differ between the two paths"
        );
    }
}
