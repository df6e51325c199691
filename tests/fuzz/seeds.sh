#!/bin/sh
# seeds.sh OUTDIR - write the fuzzers' seed corpora:
#   OUTDIR/proto   every hex test vector of proto/PROTOCOL.md (section 10), one
#                  file each, the requests pipelined into one stream, and
#                  hand-made hostile headers (lengths at and over the caps,
#                  truncated messages);
#   OUTDIR/scene   the scenes inside the RENDER, SET_SCENE and SCENE vectors
#                  (184 bytes, PROTOCOL.md 6.4), plus a few edge scenes;
#   OUTDIR/modbus  hand-made Modbus TCP ADUs (every function the door serves,
#                  exceptions, bad MBAP headers, pipelined and truncated);
#   OUTDIR/http    queries of /frame.png (first byte even) and PUT /scene
#                  bodies (odd), good and bad, the GET /scene JSON among them.
# Only sh and perl (perl-base is in every Debian), so CI needs nothing more.
set -eu
out=${1:?usage: seeds.sh OUTDIR}
doc=${PROTOCOL_MD:-proto/PROTOCOL.md}
[ -r "$doc" ] || { echo "seeds.sh: $doc not found (run from the repository root)" >&2; exit 1; }
mkdir -p "$out/proto" "$out/scene" "$out/modbus" "$out/http"

# One file per "#### Vector `NAME` (N bytes)" block; the byte count is checked.
perl -e '
    my ($doc, $dir) = @ARGV;
    open my $f, "<", $doc or die "$doc: $!";
    local $/;
    my $t = <$f>;
    my $n = 0;
    while ($t =~ /^#### Vector `([^`]+)` \((\d+) bytes\)\s*\n```[^\n]*\n(.*?)^```/msg) {
        my ($name, $len, $blk) = ($1, $2, $3);
        my $hex = "";
        for my $l (split /\n/, $blk) {
            $l =~ s/^[0-9a-fA-F]{4}\s+//;
            $l =~ s/\s+//g;
            $hex .= $l;
        }
        die "vector $name: ", length($hex) / 2, " bytes, doc says $len\n"
            if length($hex) != 2 * $len;
        (my $file = $name) =~ s/[^A-Za-z0-9]+/_/g;
        open my $o, ">", "$dir/$file" or die "$dir/$file: $!";
        binmode $o;
        print $o pack("H*", $hex);
        close $o;
        $n++;
    }
    die "no vectors found in $doc\n" if $n == 0;
' "$doc" "$out/proto"

p=$out/proto
# hex string -> file
hex() { perl -e 'binmode STDOUT; print pack("H*", join("", @ARGV) =~ s/\s+//gr)' "$@"; }

# The requests of the doc pipelined, as a client that does not wait would send them.
cat "$p/HELLO" "$p/PING" "$p/RENDER" "$p/RENDER_CURRENT" "$p/GET_SCENE" "$p/SET_SCENE" \
    "$p/WAIT_SCENE" "$p/GET_LAST_FRAME" "$p/STATS" >"$p/pipelined_requests"
cat "$p/HELLO_OK" "$p/PONG" "$p/FRAME" "$p/SCENE" "$p/FRAME_rgb_only" "$p/FRAME_run_coded" "$p/STATS_REPLY" \
    "$p/ERROR" "$p/ERROR_fatal" >"$p/pipelined_replies"
# Headers with lengths at and past the caps (no payload follows: truncated).
hex 42545250 01 01 0000 00000001 00000104 >"$p/hello_len_at_cap"        # 260
hex 42545250 01 01 0000 00000001 00000105 >"$p/hello_len_over_cap"      # 261: MALFORMED
hex 42545250 01 03 0000 00000005 00001000 >"$p/render_len_4096"         # over cap, skippable
hex 42545250 01 03 0000 00000005 00001001 >"$p/render_len_4097"         # TOO_BIG, fatal
hex 42545250 01 42 0000 00000004 00001000 >"$p/unknown_len_4096"
hex 42545250 01 84 0000 00000003 10000000 >"$p/frame_len_256mib"        # FRAME at BT_MAX_PAYLOAD
hex 42545250 01 84 0000 00000003 10000001 >"$p/frame_len_over"
hex 42545250 01 03 0000 00000003 ffffffff >"$p/render_len_max"
hex 42545250 02 ff 0000 00000000 00000004 0002 0000 >"$p/error_v2_bad_version"
# A HELLO announcing a 256-byte token, and 300.
hex 42545250 01 01 0000 00000001 00000104 0001 0100 >"$p/hello_token_256_truncated"
hex 42545250 01 01 0000 00000001 00000004 0001 012c >"$p/hello_token_300"
# FRAME 16384 x 16384 (over the pixel cap) and 7680 x 4320 with depth, truncated.
hex 42545250 01 84 0000 00000003 00000010 00004000 00004000 00000001 00000001 >"$p/frame_too_many_px"
hex 42545250 01 84 0000 00000003 0dd7c050 00001e00 000010e0 00000003 00000001 >"$p/frame_8k_truncated"
# STATS_REPLY claiming 256 counters and 257; an ERROR with 255 bytes and a broken UTF-8 tail.
hex 42545250 01 89 0000 00000009 00000004 00000100 >"$p/stats_256_empty"
hex 42545250 01 89 0000 00000009 00000004 00000101 >"$p/stats_257"
{ hex 42545250 01 ff 0000 00000003 00000103 0006 00ff; perl -e 'binmode STDOUT; print "x" x 253, "\xe2\x82"'; } >"$p/error_255_cut_utf8"
# The doc's RENDER cut one byte short, and a PING with the CLOSE flag then more.
head -c 203 "$p/RENDER" >"$p/render_truncated"
{ hex 42545250 01 02 0001 00000009 00000000; cat "$p/PING"; } >"$p/ping_close_then_more"

# Scenes: the payloads of the doc's vectors (RENDER and SCENE after a u32).
tail -c +21 "$p/RENDER" >"$out/scene/default"
tail -c +17 "$p/SET_SCENE" >"$out/scene/paper_center_640x360"
tail -c +21 "$p/SCENE" >"$out/scene/default_scene_reply"
for m in 01 02 03; do # the default scene with each other method, at 16 x 16, with a sub-tile
    { head -c 80 "$out/scene/default"; hex 00000010 00000010; tail -c +89 "$out/scene/default" |
      head -c 91; hex "$m" 00 000000 10 f0 20 e0; } >"$out/scene/method_$m"
done
# eye inside the tube (on the tube circle), an eye at 1e300, fov 179.999.
{ hex 4008000000000000 0000000000000000 0000000000000000; tail -c +25 "$out/scene/default"; } \
    >"$out/scene/eye_on_tube_circle"
{ hex 7e37e43c8800759c 7e37e43c8800759c 7e37e43c8800759c; tail -c +25 "$out/scene/default"; } \
    >"$out/scene/eye_1e300"

# Modbus TCP: tid, protocol 0, length, unit 1, PDU.
m=$out/modbus
hex 0001 0000 0006 01 03 0000 0032 >"$m/fc03_all_holding"      # 50 registers
hex 0002 0000 0006 01 04 0000 0010 >"$m/fc04_all_input"
hex 0003 0000 0006 01 01 0000 0001 >"$m/fc01_coil"
hex 0004 0000 0006 01 02 0000 0001 >"$m/fc02_discrete"
hex 0005 0000 0006 01 05 0000 ff00 >"$m/fc05_render_now"
hex 0006 0000 0006 01 06 002d 0140 >"$m/fc06_width_320"
hex 0007 0000 000b 01 10 0012 0002 04 4248 0000 >"$m/fc16_fov_50"
hex 0008 0000 001b 01 10 0000 000a 14 0000 0000 c100 0000 40c0 0000 0000 0000 0000 0000 \
    >"$m/fc16_eye_target"
hex 0009 0000 0008 01 0f 0000 0001 01 01 >"$m/fc15_coil"
hex 000a 0000 0006 01 10 0013 0002 >"$m/fc16_half_float"
hex 000b 0000 0006 01 2b 0e01 0000 >"$m/fc43_unsupported"
hex 000c 0000 0006 01 83 0000 0001 >"$m/fc_over_0x80"
hex 000d 0001 0006 01 03 0000 0001 >"$m/bad_protocol_id"
hex 000e 0000 0001 01 >"$m/length_1"
hex 000f 0000 00ff 01 03 >"$m/length_255"
hex 0010 0000 00fe 01 10 0000 007b f6 >"$m/length_254_truncated"
hex 0011 0000 0006 01 03 0030 0002 >"$m/fc03_past_map"
cat "$m/fc03_all_holding" "$m/fc06_width_320" "$m/fc16_fov_50" "$m/fc05_render_now" \
    "$m/fc04_all_input" >"$m/pipelined"
h="$out/http"
printf 'qsize=320x240&fov=30&eye=1,-7,5' >"$h/query_view"
printf 'qtorus=3,0.5&torus=1,0.2&center=1,0,0&color=9,9,9&sphere=0,0,2,0.5&color=1,2,3' >"$h/query_objects"
printf 'qplane=0,0,-1,0,0,1&method=paper&policy=center&aa=2' >"$h/query_plane"
printf 'qfov=abc&size=0x1&zoom&scene=/etc/passwd' >"$h/query_bad"
printf '%s' '1{"width": 32, "height": 24, "eye": [0, -8, 6], "target": [0, 0, 0], "up": [0, 0, 1], "fov": 50, "light": [0, 0, 10], "method": "backtrace", "policy": "depth", "aa": 1, "tori": [{"R": 3, "r": 0.5, "center": [0, 0, 0], "axis": [0, 0, 1], "color": [246, 217, 150]}], "spheres": [{"center": [0, 0, 2], "radius": 0.5, "color": [1, 2, 3]}], "planes": [{"point": [0, 0, -1], "normal": [0, 0, 1], "color": [4, 5, 6]}]}' >"$h/json_scene"
printf '%s' '1{"fov": 33.5, "tori": [{"R": 2.5}, {"R": 1, "r": 0.25, "center": [1, 0, 0.5]}]}' >"$h/json_tori"
printf '%s' '1{"fov": 1e999, "eye": [1, 2], "method": "x\\y", "tori": []}' >"$h/json_bad"
echo "seeds: $(ls "$out/proto" | wc -l) proto, $(ls "$out/scene" | wc -l) scene, $(ls "$out/modbus" | wc -l) modbus, $(ls "$out/http" | wc -l) http in $out"
