"""Independent readers for echo3d's session and volume files (installed by .ci/run):
the `mcap` package for sessions, SimpleITK for .mha/.nrrd volumes, pynrrd for .igs.nrrd
sequences. Prints one JSON line for the Rust test to compare with what it wrote.

usage: session_readers.py mcap FILE | volume FILE | sequence FILE
"""
import hashlib
import json
import struct
import sys


def read_mcap(path):
    from mcap.reader import make_reader

    counts, first, frames_sha = {}, None, hashlib.sha256()
    with open(path, "rb") as f:
        reader = make_reader(f)
        header = reader.get_header()
        for _schema, channel, message in reader.iter_messages():
            counts[channel.topic] = counts.get(channel.topic, 0) + 1
            if channel.topic == "/echo3d/frame":
                (n,) = struct.unpack_from("<I", message.data, 0)
                meta = json.loads(message.data[4 : 4 + n])
                pixels = message.data[4 + n :]
                assert len(pixels) == meta["width"] * meta["height"], "pixel count"
                frames_sha.update(pixels)
                if first is None:
                    first = {"number": meta["number"], "sha256": hashlib.sha256(pixels).hexdigest()}
        summary = reader.get_summary()
        channels = sorted(c.topic for c in summary.channels.values()) if summary else []
    return {"profile": header.profile, "counts": counts, "channels": channels, "first_frame": first,
            "all_frames_sha256": frames_sha.hexdigest()}


def read_volume(path):
    import SimpleITK as sitk

    img = sitk.ReadImage(path)
    arr = sitk.GetArrayFromImage(img)  # z, y, x: the file's voxel order
    return {"dims": list(img.GetSize()), "spacing": list(img.GetSpacing()), "origin": list(img.GetOrigin()),
            "sha256": hashlib.sha256(arr.tobytes()).hexdigest()}


def read_sequence(path):
    import nrrd

    data, header = nrrd.read(path, index_order="C")  # frames, rows, columns
    return {"sizes": [int(s) for s in header["sizes"]], "kinds": list(header.get("kinds", [])),
            "sha256": hashlib.sha256(data.tobytes()).hexdigest(),
            "first_transform": header.get("Seq_Frame0000_ProbeToTrackerTransform")}


if __name__ == "__main__":
    kind, path = sys.argv[1], sys.argv[2]
    print(json.dumps({"mcap": read_mcap, "volume": read_volume, "sequence": read_sequence}[kind](path)))
