"""Independent reader for the MCAP interoperability test: reads a Sentinel recording with the
official `mcap` Python package (no Sentinel code) and prints what it found as JSON."""

import json
import sys

from mcap.reader import make_reader


def main(path: str) -> None:
    with open(path, "rb") as f:
        reader = make_reader(f)
        summary = reader.get_summary()
        found = {"count": 0, "topics": [], "schemas": [], "first": None, "last": None}
        for schema, channel, message in reader.iter_messages():
            if channel.topic not in found["topics"]:
                found["topics"].append(channel.topic)
                found["schemas"].append(
                    {
                        "name": schema.name,
                        "encoding": schema.encoding,
                        "message_encoding": channel.message_encoding,
                        "channel_order": channel.metadata.get("channel_order"),
                        "required": json.loads(schema.data)["required"],
                    }
                )
            frame = json.loads(message.data)
            assert message.log_time == frame["timestamp_ns"], "log time is the robot clock"
            assert len(frame["torques"]) == 12
            found["count"] += 1
            found["last"] = frame
            if found["first"] is None:
                found["first"] = frame
        found["summary_messages"] = summary.statistics.message_count if summary else None
        compressions = {c.compression for c in summary.chunk_indexes} if summary else set()
        found["compression"] = sorted(compressions)
    print(json.dumps(found))


if __name__ == "__main__":
    main(sys.argv[1])
