"""Reads an alarm clip with the official `mcap` package, as Foxglove's users' scripts would.

    read_clip.py CLIP.mcap ALARM_END_NS

Prints JSON: message counts per topic, the encodings, the alarm metadata, the log-time range,
the /window message ending at ALARM_END_NS and the /reconstruction values at that frame.
"""
import json
import sys

from mcap.reader import make_reader


def main(path, alarm_end_ns):
    counts, schema_encodings, message_encodings = {}, set(), set()
    first, last = None, None
    alarm_window, reconstructed_at_end = None, None
    with open(path, "rb") as f:
        reader = make_reader(f)
        metadata = {m.name: dict(m.metadata) for m in reader.iter_metadata()}
        for schema, channel, message in reader.iter_messages(log_time_order=True):
            counts[channel.topic] = counts.get(channel.topic, 0) + 1
            schema_encodings.add(schema.encoding)
            message_encodings.add(channel.message_encoding)
            first = message.log_time if first is None else min(first, message.log_time)
            last = message.log_time if last is None else max(last, message.log_time)
            body = json.loads(message.data)
            stamp = body["timestamp"]
            if stamp["sec"] * 1_000_000_000 + stamp["nsec"] != message.log_time:
                raise SystemExit(f"{channel.topic}: timestamp field differs from log time")
            if message.log_time == alarm_end_ns:
                if channel.topic == "/window":
                    alarm_window = body
                elif channel.topic == "/reconstruction":
                    reconstructed_at_end = body["reconstructed"]
    print(json.dumps({
        "counts": counts,
        "schema_encodings": sorted(schema_encodings),
        "message_encodings": sorted(message_encodings),
        "metadata": metadata.get("sentinel.alarm", {}),
        "log_time_range": [first, last],
        "alarm_window": alarm_window,
        "reconstructed_at_alarm_end": reconstructed_at_end,
    }))


if __name__ == "__main__":
    main(sys.argv[1], int(sys.argv[2]))
