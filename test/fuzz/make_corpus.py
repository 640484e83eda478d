#!/usr/bin/env python3
"""Writes the malformed-input corpus into OUT (generated, so nothing large is committed).

make_corpus.py OUT BASE_CHECKPOINT PROB_CHECKPOINT

Checkpoints are edited at the zip level, as a hand-edited or damaged file would be: a LibTorch
archive is a stored (uncompressed) zip of data.pkl (which holds our metadata JSON as a pickled
string) and one record per tensor storage (data/N).
"""
import json
import math
import os
import random
import struct
import sys
import zipfile
import zlib


def png(path, width, height, channels, pixel):
    """8-bit PNG (grey or RGB); pixel(x, y) -> int or tuple. Rows are made with bytes ops."""
    kind = {1: 0, 3: 2}[channels]
    rows = []
    for y in range(height):
        row = bytearray([0])
        for x in range(width):
            p = pixel(x, y)
            row += bytes(p if isinstance(p, tuple) else (p,))
        rows.append(bytes(row))
    raw = b"".join(rows)

    def chunk(tag, data):
        c = tag + data
        return struct.pack(">I", len(data)) + c + struct.pack(">I", zlib.crc32(c) & 0xFFFFFFFF)

    with open(path, "wb") as f:
        f.write(b"\x89PNG\r\n\x1a\n")
        f.write(chunk(b"IHDR", struct.pack(">IIBBBBB", width, height, 8, kind, 0, 0, 0)))
        f.write(chunk(b"IDAT", zlib.compress(raw, 6)))
        f.write(chunk(b"IEND", b""))


def big_grey_png(path, width, height):
    """A uniform grey PNG of any size without building Python rows pixel by pixel."""
    row = b"\x00" + b"\x80" * width
    comp = zlib.compressobj(6)
    data = b"".join(comp.compress(row) for _ in range(height)) + comp.flush()

    def chunk(tag, payload):
        c = tag + payload
        return struct.pack(">I", len(payload)) + c + struct.pack(">I", zlib.crc32(c) & 0xFFFFFFFF)

    with open(path, "wb") as f:
        f.write(b"\x89PNG\r\n\x1a\n")
        f.write(chunk(b"IHDR", struct.pack(">IIBBBBB", width, height, 8, 0, 0, 0, 0)))
        f.write(chunk(b"IDAT", data))
        f.write(chunk(b"IEND", b""))


def pfm(path, width, height, values, header=None, channels=1):
    """Little-endian PFM (scale -1), rows bottom first; `header` overrides the header text."""
    magic = "PF" if channels == 3 else "Pf"
    head = header if header is not None else f"{magic}\n{width} {height}\n-1\n"
    with open(path, "wb") as f:
        f.write(head.encode("latin-1"))
        f.write(struct.pack("<%df" % len(values), *values))


def read_zip(path):
    with zipfile.ZipFile(path) as z:
        return [(i.filename, z.read(i.filename)) for i in z.infolist()]


def write_zip(path, entries):
    with zipfile.ZipFile(path, "w", zipfile.ZIP_STORED) as z:
        for name, data in entries:
            z.writestr(zipfile.ZipInfo(name), data)


def records(entries):
    """Tensor storage records (data/N), largest first."""
    recs = [(n, d) for n, d in entries if "/data/" in n and n.rsplit("/", 1)[1].isdigit()]
    return sorted(recs, key=lambda r: -len(r[1]))


def replace_record(entries, name, data):
    return [(n, data if n == name else d) for n, d in entries]


def edit_meta(entries, edit):
    """Rewrites the metadata JSON in data.pkl (a pickled BINUNICODE string: 'X' + u32 length)."""
    out = []
    for n, d in entries:
        if n.endswith("/data.pkl"):
            i = d.find(b'{"format_version"')
            assert i >= 5 and d[i - 5:i - 4] == b"X", "metadata string not found"
            length = struct.unpack("<I", d[i - 4:i])[0]
            meta = json.loads(d[i:i + length].decode())
            text = edit(meta)
            new = (text if isinstance(text, str) else json.dumps(meta)).encode()
            d = d[:i - 5] + b"X" + struct.pack("<I", len(new)) + new + d[i + length:]
        out.append((n, d))
    return out


W, H = 128, 64  # the image pair (px)


def main():
    out, base, prob = sys.argv[1], sys.argv[2], sys.argv[3]
    os.makedirs(out, exist_ok=True)
    j = lambda name: os.path.join(out, name)

    # Images: a textured 128x64 pair (right = left shifted by 4 px) and GT.
    rnd = random.Random(12)
    tex = [[rnd.randrange(256) for _ in range(132)] for _ in range(64)]
    png(j("left.png"), W, H, 1, lambda x, y: tex[y][x + 4])
    png(j("right.png"), W, H, 1, lambda x, y: tex[y][x])
    png(j("left_colour.png"), W, H, 3, lambda x, y: (tex[y][x + 4],) * 3)
    png(j("small.png"), 96, H, 1, lambda x, y: tex[y][x])
    big_grey_png(j("huge.png"), 10000, 10000)
    with open(j("left.png"), "rb") as f:
        data = f.read()
    with open(j("truncated.png"), "wb") as f:
        f.write(data[: len(data) // 2])
    with open(j("garbage.png"), "wb") as f:
        f.write(b"\x89PNG\r\n\x1a\n" + bytes(rnd.randrange(256) for _ in range(300)))
    png(j("gt_colour.png"), W, H, 3, lambda x, y: (4, 4, 4))

    n = W * H
    pfm(j("gt.pfm"), W, H, [4.0] * n)
    pfm(j("gt_crlf.pfm"), W, H, [4.0] * n, header=f"Pf\r\n{W} {H}\r\n-1\r\n")
    pfm(j("gt_nan.pfm"), W, H, [math.nan] * n)
    pfm(j("gt_negative.pfm"), W, H, [-4.0] * n)
    pfm(j("gt_colour.pfm"), W, H, [4.0] * (3 * n), channels=3)
    pfm(j("pfm_huge_colour.pfm"), 0, 0, [1.0] * 4, header="PF\n65536 65536\n-1\n")
    pfm(j("pfm_huge_grey.pfm"), 0, 0, [1.0] * 4, header="Pf\n65536 65536\n-1\n")
    pfm(j("pfm_truncated.pfm"), W, H, [4.0] * (n // 2))
    pfm(j("pfm_bad_magic.pfm"), W, H, [4.0] * n, header=f"P6\n{W} {H}\n-1\n")
    pfm(j("pfm_zero_size.pfm"), 0, 0, [], header=f"Pf\n0 {H}\n-1\n")
    pfm(j("pfm_negative_size.pfm"), 0, 0, [4.0] * n, header=f"Pf\n-{W} {H}\n-1\n")
    pfm(j("pfm_overflow_size.pfm"), 0, 0, [4.0] * n, header=f"Pf\n99999999999 {H}\n-1\n")
    pfm(j("pfm_zero_scale.pfm"), W, H, [4.0] * n, header=f"Pf\n{W} {H}\n0\n")
    pfm(j("pfm_no_line_end.pfm"), W, H, [4.0] * n, header=f"Pf\n{W} {H}\n-1")

    # Checkpoints.
    entries = read_zip(base)
    recs = records(entries)
    largest = recs[0][0]
    write_zip(j("ck_ok.pt"), entries)
    write_zip(j("ck_zero_length_record.pt"), replace_record(entries, largest, b""))
    write_zip(j("ck_short_record.pt"), replace_record(entries, largest, recs[0][1][:16]))
    write_zip(j("ck_nan_weights.pt"),
              replace_record(entries, largest, struct.pack("<f", math.nan) * (len(recs[0][1]) // 4)))
    write_zip(j("ck_inf_weight.pt"),
              replace_record(entries, largest, struct.pack("<f", math.inf) + recs[0][1][4:]))

    def setter(**kv):
        def edit(meta):
            meta["options"].update(kv)
        return edit

    write_zip(j("ck_max_disparity_100000.pt"), edit_meta(entries, setter(max_disparity=100000)))
    write_zip(j("ck_inflated_features.pt"),
              edit_meta(entries, setter(features=512, volume_features=512)))
    write_zip(j("ck_inflated_within_bounds.pt"),
              edit_meta(entries, setter(features=128, volume_features=64, residual_blocks=16)))
    write_zip(j("ck_residual_blocks_0.pt"), edit_meta(entries, setter(residual_blocks=0)))
    write_zip(j("ck_residual_blocks_8.pt"), edit_meta(entries, setter(residual_blocks=8)))
    write_zip(j("ck_hourglass_levels_9.pt"), edit_meta(entries, setter(hourglass_levels=9)))
    write_zip(j("ck_refine_blocks_99.pt"), edit_meta(entries, setter(refine_blocks=99)))
    write_zip(j("ck_refine_blocks_2.pt"), edit_meta(entries, setter(refine_blocks=2)))
    write_zip(j("ck_refine_blocks_text.pt"), edit_meta(entries, setter(refine_blocks="four")))
    write_zip(j("ck_negative_features.pt"), edit_meta(entries, setter(features=-16)))
    write_zip(j("ck_variant_probabilistic.pt"), edit_meta(entries, setter(variant="probabilistic")))
    write_zip(j("ck_format_version_2.pt"),
              edit_meta(entries, lambda m: m.__setitem__("format_version", 2)))
    write_zip(j("ck_metadata_not_json.pt"), edit_meta(entries, lambda m: "{not json"))
    write_zip(j("ck_level_correlation_negative.pt"),
              edit_meta(entries, lambda m: m.__setitem__("propagation_level_correlation", -3)))
    write_zip(j("ck_variance_scale_zero.pt"),
              edit_meta(entries, lambda m: m.__setitem__("propagation_variance_scale", 0)))
    write_zip(j("ck_level_correlation_text.pt"),
              edit_meta(entries, lambda m: m.__setitem__("propagation_level_correlation", "eight")))
    write_zip(j("ck_options_missing.pt"), edit_meta(entries, lambda m: m.pop("options")))
    write_zip(j("ck_no_records.pt"), [(n, d) for n, d in entries if (n, d) not in recs])
    with open(base, "rb") as f:
        data = f.read()
    with open(j("ck_truncated_file.pt"), "wb") as f:
        f.write(data[: len(data) // 2])
    open(j("ck_empty_file.pt"), "wb").close()
    with open(j("ck_garbage.pt"), "wb") as f:
        f.write(bytes(rnd.randrange(256) for _ in range(4096)))
    # The Bayesian model: a posterior record (weight_rho) zeroed in length.
    pentries = read_zip(prob)
    precs = records(pentries)
    write_zip(j("ck_prob_zero_length_record.pt"), replace_record(pentries, precs[1][0], b""))

    # Middlebury 2014 scenes for evaluate (calib.txt and GT).
    calib_ok = ("cam0=[100 0 32; 0 100 16; 0 0 1]\ncam1=[100 0 32; 0 100 16; 0 0 1]\n"
                f"doffs=0\nbaseline=100\nwidth={W}\nheight={H}\nndisp=32\n")
    scenes = {
        "mb_ok": (calib_ok, "gt.pfm"),
        "mb_gt_nan": (calib_ok, "gt_nan.pfm"),
        "mb_gt_negative": (calib_ok, "gt_negative.pfm"),
        "mb_gt_colour": (calib_ok, "gt_colour.pfm"),
        "mb_gt_huge_header": (calib_ok, "pfm_huge_colour.pfm"),
        "mb_calib_no_ndisp": (calib_ok.replace("ndisp=32\n", ""), "gt.pfm"),
        "mb_calib_ndisp_huge": (calib_ok.replace("ndisp=32", "ndisp=99999999999"), "gt.pfm"),
        "mb_calib_width_mismatch": (calib_ok.replace(f"width={W}", "width=640"), "gt.pfm"),
        "mb_calib_bad_matrix": (calib_ok.replace("cam0=[100 0 32;", "cam0=[100 zero 32;"), "gt.pfm"),
        "mb_calib_nan": (calib_ok.replace("baseline=100", "baseline=nan"), "gt.pfm"),
        "mb_calib_binary": ("\x00\xff\x10garbage\n", "gt.pfm"),
    }
    for name, (calib, gt) in scenes.items():
        d = os.path.join(out, name, "scene")
        os.makedirs(d, exist_ok=True)
        for src, dst in (("left.png", "im0.png"), ("right.png", "im1.png"), (gt, "disp0GT.pfm")):
            with open(j(src), "rb") as f, open(os.path.join(d, dst), "wb") as g:
                g.write(f.read())
        with open(os.path.join(d, "calib.txt"), "w", encoding="latin-1") as f:
            f.write(calib)


if __name__ == "__main__":
    main()
