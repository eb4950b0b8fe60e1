"""Recordings written by the Python `mcap` writer that rtdrive must refuse, not trust.

Usage: foreign_recordings.py OUTDIR STATE_SCHEMA
Writes into OUTDIR, and prints one per line, files a foreign tool could produce: valid MCAP
with other schemas, or rtdrive's topic and metadata names over contents that are not
rtdrive's. STATE_SCHEMA is the schema name of rtdrive's state topic.
"""

import os
import random
import sys

from mcap.writer import CompressionType, Writer

out, state_schema = sys.argv[1], sys.argv[2]
rng = random.Random(21)
SCENARIO = b'scenario = "x"\nlaw = "dynamic"\n'


def write(name, body, **options):
    path = os.path.join(out, name)
    with open(path, "wb") as f:
        w = Writer(f, **options)
        w.start(profile="foreign", library="python-mcap")
        body(w)
        w.finish()
    print(path)


def controller_run(w):
    w.add_metadata("rtdrive.run", {"role": "controller", "clock": "realtime"})


def foreign_topics(w):
    sid = w.register_schema(name="foo.Pose", encoding="jsonschema", data=b'{"type": "object"}')
    cid = w.register_channel(topic="/foo/pose", message_encoding="json", schema_id=sid)
    for k in range(200):
        w.add_message(cid, log_time=k * 1000, publish_time=k * 1000, data=b'{"x": %d}' % k)


def our_topic_as_json(w):
    controller_run(w)
    w.add_attachment(0, 0, "scenario.toml", "application/toml", SCENARIO)
    sid = w.register_schema(name=state_schema, encoding="jsonschema", data=b"{}")
    cid = w.register_channel(
        topic="/rtdrive/controller/state", message_encoding="json", schema_id=sid
    )
    for k in range(50):
        w.add_message(cid, log_time=k, publish_time=k, data=b'{"seq": %d}' % k)


def our_schema_over_noise(w):
    controller_run(w)
    w.add_attachment(0, 0, "scenario.toml", "application/toml", SCENARIO)
    sid = w.register_schema(name=state_schema, encoding="protobuf", data=b"not a descriptor")
    cid = w.register_channel(
        topic="/rtdrive/controller/state", message_encoding="protobuf", schema_id=sid
    )
    for k in range(50):
        noise = bytes(rng.randrange(256) for _ in range(rng.randrange(1, 80)))
        w.add_message(cid, log_time=k, publish_time=k, data=noise)


def controller_run_without_scenario(w):
    controller_run(w)
    foreign_topics(w)


def controller_run_with_a_broken_scenario(w):
    controller_run(w)
    w.add_attachment(0, 0, "scenario.toml", "application/toml", b"\xff\xfe [[[ not toml")
    foreign_topics(w)


write("foreign-topics.mcap", foreign_topics)
write("foreign-topics-unchunked.mcap", foreign_topics, use_chunking=False)
write("foreign-topics-lz4.mcap", foreign_topics, compression=CompressionType.LZ4)
write("our-topic-as-json.mcap", our_topic_as_json)
write("our-schema-over-noise.mcap", our_schema_over_noise, compression=CompressionType.NONE)
write("controller-run-without-scenario.mcap", controller_run_without_scenario)
write("controller-run-with-a-broken-scenario.mcap", controller_run_with_a_broken_scenario)
