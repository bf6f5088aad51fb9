"""An independent OpenIGTLink server for echo3d's interoperability test, built on pyigtl.

Reads a PLUS sequence (.igs.mha, MetaImage with zlib data) and its PLUS config with plain
Python, computes each frame's ImageToReference = inv(ReferenceToTracker) @ ProbeToTracker
@ ImageToProbe with numpy, and streams the frames as IMAGE messages (uint8, the pose in
the IMAGE matrix, device "Image_Reference"), with a STRING message first (a type echo3d
skips), at 30 frames/s as a scanner would. Prints "PORT <n>" once listening, waits for one client, sends every frame, then
waits a moment and exits. Frames whose transforms are not OK are not sent.
"""

import argparse
import sys
import time
import xml.etree.ElementTree as ET
import zlib

import numpy as np
import pyigtl


def read_sequence(path):
    data = open(path, "rb").read()
    marker = b"ElementDataFile = LOCAL\n"
    end = data.index(marker) + len(marker)
    fields = {}
    for line in data[:end].decode("latin-1").splitlines():
        if " = " in line:
            k, v = line.split(" = ", 1)
            fields[k.strip()] = v.strip()
    w, h, n = (int(x) for x in fields["DimSize"].split())
    payload = data[end:]
    if fields.get("CompressedData", "False") == "True":
        payload = zlib.decompress(payload)
    pixels = np.frombuffer(payload, dtype=np.uint8)[: w * h * n].reshape(n, h, w)
    return fields, pixels


def matrix(text):
    return np.array([float(x) for x in text.split()], dtype=np.float64).reshape(4, 4)


def image_to_probe(config_path):
    root = ET.parse(config_path).getroot()
    for t in root.iter("Transform"):
        if t.get("From") == "Image" and t.get("To") == "Probe":
            return matrix(t.get("Matrix"))
    raise SystemExit(f"{config_path}: no Image->Probe transform")


def main():
    p = argparse.ArgumentParser()
    p.add_argument("--seq", required=True)
    p.add_argument("--config", required=True)
    p.add_argument("--fps", type=float, default=30.0, help="frames per second (0: as fast as possible)")
    a = p.parse_args()
    fields, pixels = read_sequence(a.seq)
    i2p = image_to_probe(a.config)
    server = pyigtl.OpenIGTLinkServer(port=0, local_server=True)
    print(f"PORT {server.server_address[1]}", flush=True)
    t0 = time.time()
    while not server.is_connected():
        if time.time() - t0 > 60:
            raise SystemExit("no client within 60 s")
        time.sleep(0.01)
    server.send_message(pyigtl.StringMessage("hello from pyigtl", device_name="Greeting"), wait=True)
    sent = 0
    for k in range(pixels.shape[0]):
        pre = f"Seq_Frame{k:04d}_"
        ok = all(fields.get(pre + s) == "OK" for s in
                 ("ProbeToTrackerTransformStatus", "ReferenceToTrackerTransformStatus", "ImageStatus"))
        if not ok:
            continue
        p2t = matrix(fields[pre + "ProbeToTrackerTransform"])
        r2t = matrix(fields[pre + "ReferenceToTrackerTransform"])
        i2r = np.linalg.inv(r2t) @ p2t @ i2p
        ts = float(fields.get(pre + "Timestamp", k / 30.0))
        msg = pyigtl.ImageMessage(pixels[k][np.newaxis, :, :], ijk_to_world_matrix=i2r,
                                  device_name="Image_Reference", timestamp=1000.0 + ts)
        server.send_message(msg, wait=True)
        sent += 1
        if a.fps > 0:
            time.sleep(1.0 / a.fps)
    print(f"SENT {sent}", file=sys.stderr, flush=True)
    time.sleep(1.0)
    server.stop()


if __name__ == "__main__":
    sys.exit(main())
