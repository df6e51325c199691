# backtrace - top-level Makefile.
#
#   make            build bin/btclient, bin/btserver and the tools
#   make demo       install missing dependencies, build, render torus.png
#   make test       build and run every test (unit, then integration)
#   make sanitize   the tests again under ASan + UBSan (objects in build/san)
#   make check      the full check, what CI runs: test, sanitize, fuzz-short
#   make soak       the full soak: 10,000 frames (make test runs 2,000)
#   make bench      the renderer benchmark (one core), the server's and the HTTP door's
#   make figures    the paper's figures 4.1-4.3 and hole maps: figures/*.png + CSVs
#   make docker-test  build the Docker image, run it on loopback, check it (not in test)
#   make install    btserver, btclient and their man pages (PREFIX, DESTDIR)
#   make uninstall  removes what install put there (same PREFIX, DESTDIR)
#   make clean
#
# Sources are found by folder, so a new .c file in a room needs no edit here:
#   worker/*.c  -> build/libbtworker.a   (no sockets, no files)
#   proto/*.c   -> build/libbtproto.a    (the wire codec)
#   client/*.c client/*.cc -> bin/btclient (client/noimage/ instead of *.cc: bin/btclient-noimage)
#   server/*.c  -> bin/btserver
#   tests/unit/test_*.c, tests/integration/test_*.c -> one Criterion binary each
#   tests/bench/*.c -> bin/btbench

BUILD   ?= build
BIN     ?= bin
ARCH    ?= -march=native
OPT     ?= -O2
SAN     ?=
CC      ?= gcc
CXX     ?= g++

WARN     = -Wall -Wextra -Wshadow -Wstrict-prototypes -Wno-missing-field-initializers
CFLAGS  += -std=gnu11 $(OPT) -g $(ARCH) $(WARN) -MMD -MP -I. $(SAN)
CXXFLAGS+= -std=c++17 $(OPT) -g $(ARCH) -Wall -Wextra -MMD -MP -I. $(SAN)
LDFLAGS += $(SAN)
# The renderers' inner loops are written to vectorise: let gcc's -O2 do it
# (its default "very cheap" model refuses loops of unknown trip count), and
# keep sqrt free of errno so it can.
WORKER_FLAGS = -fno-math-errno -fvect-cost-model=dynamic
# The per-pixel loops of the spheres and planes (gsdf.c) and of their
# shading (render.c), and the shading of the exact pass's rays (edge.c),
# pick with selects where a comparison may meet a NaN; gcc if-converts
# those (and so vectorises the loops) only when FP comparisons are not
# taken to trap.  Results are IEEE all the same.
$(BUILD)/worker/gsdf.o $(BUILD)/worker/render.o $(BUILD)/worker/edge.o: WORKER_FLAGS += -fno-trapping-math
# The exact pass's ray search built for x86-64-v3 and v4 besides the
# build's own ARCH: a generic build runs the widest the processor has
# (worker/rays.c); a native build does not link them.
$(BUILD)/worker/rays_v3.o: WORKER_FLAGS += -march=x86-64-v3
$(BUILD)/worker/rays_v4.o: WORKER_FLAGS += -march=x86-64-v4
LDLIBS  += -lm

OIIO_LIBS   := $(shell pkg-config --libs OpenImageIO 2>/dev/null || echo -lOpenImageIO -lOpenImageIO_Util)
MODBUS_CFLAGS := $(shell pkg-config --cflags libmodbus 2>/dev/null || echo -I/usr/include/modbus)
MODBUS_LIBS := $(shell pkg-config --libs libmodbus 2>/dev/null || echo -lmodbus)
CRIT_LIBS   := $(shell pkg-config --libs criterion 2>/dev/null || echo -lcriterion)
# the HTTP door: libmicrohttpd, TurboJPEG, libpng (server/http.h, server/img.h)
HTTP_LIBS   := $(shell pkg-config --libs libmicrohttpd libturbojpeg libpng 2>/dev/null || echo -lmicrohttpd -lturbojpeg -lpng16)

WORKER_SRC  := $(wildcard worker/*.c)
PROTO_SRC   := $(wildcard proto/*.c)
CLIENT_SRC  := $(wildcard client/*.c)
CLIENT_CXX  := $(wildcard client/*.cc)
SERVER_SRC  := $(wildcard server/*.c)
UNIT_SRC    := $(wildcard tests/unit/test_*.c)
INTEG_SRC   := $(wildcard tests/integration/test_*.c)
BENCH_SRC   := $(wildcard tests/bench/*.c)
TESTLIB_SRC := $(wildcard tests/lib/*.c)

obj = $(patsubst %.c,$(BUILD)/%.o,$(filter %.c,$(1))) $(patsubst %.cc,$(BUILD)/%.o,$(filter %.cc,$(1)))

LIBWORKER := $(BUILD)/libbtworker.a
LIBPROTO  := $(BUILD)/libbtproto.a
# The network client (client/net.h) as a library: btclient, the tests and
# the server benchmark link it.
CLIENT_LIB_SRC := client/net.c
LIBCLIENT := $(BUILD)/libbtclient.a
TESTLIB   := $(call obj,$(TESTLIB_SRC))

UNIT_BINS  := $(patsubst tests/unit/%.c,$(BIN)/tests/%,$(UNIT_SRC))
INTEG_BINS := $(patsubst tests/integration/%.c,$(BIN)/tests/%,$(INTEG_SRC))

PROGRAMS := $(BIN)/btclient $(BIN)/btclient-noimage
ifneq ($(SERVER_SRC),)
PROGRAMS += $(BIN)/btserver
endif
ifneq ($(BENCH_SRC),)
PROGRAMS += $(BIN)/btbench
endif
ifneq ($(wildcard tests/figures/*.c),)
PROGRAMS += $(BIN)/btfigures
endif

.PHONY: all demo test sanitize check soak bench clean deps
# keep object files of test binaries (they are intermediate to make)
.SECONDARY:
all: $(PROGRAMS)

$(BUILD)/%.o: %.c
	@mkdir -p $(dir $@)
	$(CC) $(CFLAGS) $(if $(filter server/%,$<),$(MODBUS_CFLAGS)) $(if $(filter worker/%,$<),$(WORKER_FLAGS)) -c $< -o $@

$(BUILD)/%.o: %.cc
	@mkdir -p $(dir $@)
	$(CXX) $(CXXFLAGS) -c $< -o $@

$(LIBWORKER): $(call obj,$(WORKER_SRC))
	@mkdir -p $(dir $@)
	rm -f $@ && ar rcs $@ $^

$(LIBPROTO): $(call obj,$(PROTO_SRC))
	@mkdir -p $(dir $@)
	rm -f $@ && ar rcs $@ $^

$(LIBCLIENT): $(call obj,$(CLIENT_LIB_SRC))
	@mkdir -p $(dir $@)
	rm -f $@ && ar rcs $@ $^

# The client has one C++ file (the OpenImageIO shim), so the C++ driver links it.
$(BIN)/btclient: $(call obj,$(filter-out $(CLIENT_LIB_SRC),$(CLIENT_SRC)) $(CLIENT_CXX)) $(LIBCLIENT) $(LIBPROTO) $(LIBWORKER)
	@mkdir -p $(dir $@)
	$(CXX) $(LDFLAGS) $^ -o $@ $(OIIO_LIBS) $(LDLIBS)

# The same client without OpenImageIO (client/noimage/): it writes no image,
# and needs only libc, so the Docker image carries it for its health check.
$(BIN)/btclient-noimage: $(call obj,$(filter-out $(CLIENT_LIB_SRC),$(CLIENT_SRC)) client/noimage/image_none.c) $(LIBCLIENT) $(LIBPROTO) $(LIBWORKER)
	@mkdir -p $(dir $@)
	$(CC) $(LDFLAGS) $^ -o $@ $(LDLIBS)

# The HTTP door parses scene overrides with btclient's own flag parser
# (client/cli.c, server/httpscene.h): those client objects, without OpenImageIO.
SERVER_CLI_OBJ := $(call obj,client/cli.c client/noimage/image_none.c)
$(BIN)/btserver: $(call obj,$(SERVER_SRC)) $(SERVER_CLI_OBJ) $(LIBCLIENT) $(LIBPROTO) $(LIBWORKER)
	@mkdir -p $(dir $@)
	$(CC) $(LDFLAGS) $^ -o $@ $(MODBUS_LIBS) $(HTTP_LIBS) $(LDLIBS)

$(BIN)/btbench: $(call obj,$(BENCH_SRC)) $(TESTLIB) $(LIBWORKER)
	@mkdir -p $(dir $@)
	$(CC) $(LDFLAGS) $^ -o $@ $(LDLIBS)

# Test binaries link every library (and tests/lib helpers); server objects
# other than main are available to unit tests through libbtserver.a.
SERVER_LIB_OBJ := $(filter-out $(BUILD)/server/main.o,$(call obj,$(SERVER_SRC))) $(SERVER_CLI_OBJ)
LIBSERVER := $(BUILD)/libbtserver.a
$(LIBSERVER): $(SERVER_LIB_OBJ)
	@mkdir -p $(dir $@)
	rm -f $@ && ar rcs $@ $^

$(BIN)/tests/%: $(BUILD)/tests/unit/%.o $(TESTLIB) $(if $(SERVER_LIB_OBJ),$(LIBSERVER)) $(LIBCLIENT) $(LIBPROTO) $(LIBWORKER)
	@mkdir -p $(dir $@)
	$(CC) $(LDFLAGS) $^ -o $@ $(CRIT_LIBS) $(MODBUS_LIBS) $(HTTP_LIBS) $(LDLIBS)

# test_http decodes the door's PNGs
$(BIN)/tests/test_http: LDLIBS += -lpng16
$(BIN)/tests/%: $(BUILD)/tests/integration/%.o $(TESTLIB) $(LIBCLIENT) $(LIBPROTO) $(LIBWORKER)
	@mkdir -p $(dir $@)
	$(CC) $(LDFLAGS) $^ -o $@ $(CRIT_LIBS) $(LDLIBS)

# Unit tests first (fast, no processes), then integration tests against the
# real binaries.  Each binary runs on its own so one failure names its file.
# Criterion's own workers are capped at 2: this machine has two cores.
test: all $(UNIT_BINS) $(INTEG_BINS)
	@BT_BIN=$(abspath $(BIN)) scripts/run-tests.sh $(UNIT_BINS) $(INTEG_BINS)

# The soak runs 1,000 frames here: ASan looks for memory errors, and its
# quarantine makes the soak's RSS figures meaningless (they are not checked).
sanitize:
	LSAN_OPTIONS=suppressions=$(abspath tests/lsan.supp) \
	UBSAN_OPTIONS=print_stacktrace=1:halt_on_error=1 BT_SOAK_FRAMES=$${BT_SOAK_FRAMES:-1000} \
	$(MAKE) BUILD=build/san BIN=build/san/bin OPT=-O1 \
	    SAN="-fsanitize=address,undefined -fno-omit-frame-pointer -fno-sanitize-recover=undefined" test

# Everything CI runs (.ci/run), one after the other: a failure stops it.
check:
	$(MAKE) -j2 test
	$(MAKE) -j2 sanitize
	$(MAKE) -j2 fuzz-short

soak: all $(BIN)/tests/test_soak
	@BT_BIN=$(abspath $(BIN)) BT_SOAK_FRAMES=10000 scripts/run-tests.sh $(BIN)/tests/test_soak

# The second run aims the camera at the near tube's centre, the case where
# constgrid and iterative apply (worker/sampling.h).
bench: all bench-server bench-http $(BIN)/aabench
	$(BIN)/btbench
	$(BIN)/aabench
	$(BIN)/btbench --no-anchors --target 0,-3,0 --sizes 640x480,1920x1080 \
	    --methods backtrace,paper,hybrid,constgrid,iterative

# btbench builds the lab prototype (if present) with the project's own flags.
$(BUILD)/tests/bench/anchors.o: CFLAGS += -DBT_BUILD_FLAGS='"$(OPT) $(ARCH)"'


# What anti-aliasing costs and buys, beside POV-Ray's (tests/bench/aa/).
AABENCH_SRC := $(wildcard tests/bench/aa/*.c)
$(BIN)/aabench: $(call obj,$(AABENCH_SRC)) $(TESTLIB) $(LIBWORKER)
	@mkdir -p $(dir $@)
	$(CC) $(LDFLAGS) $^ -o $@ $(LDLIBS)

# The server benchmark: real btservers on loopback (tests/bench/server/).
SRVBENCH_SRC := $(wildcard tests/bench/server/*.c)
$(BIN)/srvbench: $(call obj,$(SRVBENCH_SRC)) $(TESTLIB) $(LIBCLIENT) $(LIBPROTO) $(LIBWORKER)
	@mkdir -p $(dir $@)
	$(CC) $(LDFLAGS) $^ -o $@ $(LDLIBS)

# The paper's figures: bin/btfigures writes the CSVs (and the two images),
# gnuplot draws the plots (scripts/figures.sh, scripts/figures.gp).
FIG_SRC := $(wildcard tests/figures/*.c)
$(BIN)/btfigures: $(call obj,$(FIG_SRC)) $(BUILD)/client/image.o $(TESTLIB) $(LIBWORKER)
	@mkdir -p $(dir $@)
	$(CXX) $(LDFLAGS) $^ -o $@ $(OIIO_LIBS) $(LDLIBS)

.PHONY: figures
figures: $(BIN)/btfigures
	BT_BIN=$(abspath $(BIN)) scripts/figures.sh figures

# Builds the Docker image and checks it (scripts/docker-test.sh): not part of
# `make test`; skipped with a message where there is no Docker.
.PHONY: docker-test
docker-test: $(BIN)/btclient
	BT_BIN=$(abspath $(BIN)) scripts/docker-test.sh

.PHONY: bench-server
bench-server: all $(BIN)/srvbench
	BT_BIN=$(abspath $(BIN)) $(BIN)/srvbench

# The HTTP door's stream: parts/s, JPEG encode, Modbus write to part (tests/bench/http/).
HTTPBENCH_SRC := $(wildcard tests/bench/http/*.c)
$(BIN)/httpbench: $(call obj,$(HTTPBENCH_SRC)) $(BUILD)/server/img.o $(TESTLIB) $(LIBPROTO) $(LIBWORKER)
	@mkdir -p $(dir $@)
	$(CC) $(LDFLAGS) $^ -o $@ $(HTTP_LIBS) -lpthread $(LDLIBS)

.PHONY: bench-http
bench-http: all $(BIN)/httpbench
	BT_BIN=$(abspath $(BIN)) $(BIN)/httpbench

demo: deps all
	$(BIN)/btclient -o torus.png
	@echo "wrote torus.png"

deps:
	@scripts/deps.sh

clean:
	rm -rf build bin

# make install PREFIX=/usr DESTDIR=/tmp/stage: the two programs and their man
# pages, nothing else (the tests and btbench stay in the build tree).
PREFIX  ?= /usr/local
BINDIR  ?= $(PREFIX)/bin
MANDIR  ?= $(PREFIX)/share/man
INSTALL ?= install
INSTALLED_PROGRAMS := btserver btclient
INSTALLED_MAN1     := btserver.1 btclient.1

.PHONY: install uninstall
install: $(addprefix $(BIN)/,$(INSTALLED_PROGRAMS)) $(addprefix docs/,$(INSTALLED_MAN1))
	$(INSTALL) -d $(DESTDIR)$(BINDIR) $(DESTDIR)$(MANDIR)/man1
	$(INSTALL) -m 0755 $(addprefix $(BIN)/,$(INSTALLED_PROGRAMS)) $(DESTDIR)$(BINDIR)/
	$(INSTALL) -m 0644 $(addprefix docs/,$(INSTALLED_MAN1)) $(DESTDIR)$(MANDIR)/man1/

uninstall:
	rm -f $(addprefix $(DESTDIR)$(BINDIR)/,$(INSTALLED_PROGRAMS)) \
	    $(addprefix $(DESTDIR)$(MANDIR)/man1/,$(INSTALLED_MAN1))

# ---- fuzzing and valgrind ---------------------------------------------------
#   make fuzz        each libFuzzer target (tests/fuzz/fuzz_*.c) for FUZZ_SECONDS
#                    (120) s, seeded from PROTOCOL.md's vectors; prints libFuzzer's
#                    "Done N runs in S second(s)" line per target
#   make fuzz-short  the same, 30 s each (CI)
#   make valgrind    the unit tests, and the servers of the integration tests,
#                    under memcheck (objects in build/vg, built without AVX-512)
# Fuzz objects are clang's, in their own directory: nothing shared with gcc.
FUZZ_CC      ?= clang
FUZZ_BUILD   ?= build/fuzz
FUZZ_SECONDS ?= 120
FUZZ_OPT     ?= -O1
FUZZ_FLAGS   ?=
FUZZ_SAN     := -fsanitize=address,undefined -fno-sanitize-recover=undefined -fno-omit-frame-pointer
FUZZ_CFLAGS  := -std=gnu11 $(FUZZ_OPT) -g $(ARCH) $(WARN) -MMD -MP -I. $(FUZZ_SAN) -fsanitize=fuzzer-no-link
FUZZ_TARGETS := proto scene modbus http
FUZZ_BINS    := $(patsubst %,$(FUZZ_BUILD)/bin/fuzz_%,$(FUZZ_TARGETS))
FUZZ_LIB_OBJ := $(patsubst %.c,$(FUZZ_BUILD)/%.o,$(WORKER_SRC) $(PROTO_SRC))
FUZZ_MB_OBJ  := $(patsubst %,$(FUZZ_BUILD)/server/%.o,modbus listen sock state log)
# largest input per target: a whole request and more / a scene, a tile and an
# object list of a dozen records (past 188 bytes a scene has several objects) /
# pipelined ADUs
FUZZ_MAXLEN_proto  := 8300
FUZZ_MAXLEN_scene  := 1200
FUZZ_MAXLEN_modbus := 4700
FUZZ_MAXLEN_http   := 4096
# the HTTP door's query and JSON parsing, through btclient's flag parser
FUZZ_HTTP_OBJ := $(patsubst %.c,$(FUZZ_BUILD)/%.o,server/httpscene.c client/cli.c client/net.c client/noimage/image_none.c)

# The renderers' comparisons are of computed floats, useless to libFuzzer's
# comparison tracing and most of an exec's time: edge coverage only there.
FUZZ_NO_CMP := -fno-sanitize-coverage=trace-cmp
$(FUZZ_BUILD)/%.o: %.c
	@mkdir -p $(dir $@)
	$(FUZZ_CC) $(FUZZ_CFLAGS) $(if $(filter server/%,$<),$(MODBUS_CFLAGS)) $(if $(filter worker/%,$<),-fno-math-errno) $(if $(filter-out worker/scene.c,$(filter worker/%,$<)),$(FUZZ_NO_CMP)) -c $< -o $@

$(FUZZ_BUILD)/bin/fuzz_proto $(FUZZ_BUILD)/bin/fuzz_scene: $(FUZZ_BUILD)/bin/fuzz_%: $(FUZZ_BUILD)/tests/fuzz/fuzz_%.o $(FUZZ_LIB_OBJ)
	@mkdir -p $(dir $@)
	$(FUZZ_CC) -fsanitize=fuzzer,address,undefined $^ -o $@ -lm

$(FUZZ_BUILD)/bin/fuzz_http: $(FUZZ_BUILD)/tests/fuzz/fuzz_http.o $(FUZZ_HTTP_OBJ) $(FUZZ_LIB_OBJ)
	@mkdir -p $(dir $@)
	$(FUZZ_CC) -fsanitize=fuzzer,address,undefined $^ -o $@ -lm

$(FUZZ_BUILD)/bin/fuzz_modbus: $(FUZZ_BUILD)/tests/fuzz/fuzz_modbus.o $(FUZZ_MB_OBJ) $(FUZZ_LIB_OBJ)
	@mkdir -p $(dir $@)
	$(FUZZ_CC) -fsanitize=fuzzer,address,undefined $^ -o $@ $(MODBUS_LIBS) -lm

.PHONY: fuzz fuzz-short fuzz-build valgrind valgrind-run
fuzz-build: $(FUZZ_BINS)

# One target at a time (single process); new inputs go to $(FUZZ_BUILD)/corpus/T,
# crashes to $(FUZZ_BUILD)/crashes/T/, the whole log to $(FUZZ_BUILD)/fuzz_T.log.
fuzz: $(FUZZ_BINS)
	@sh tests/fuzz/seeds.sh $(FUZZ_BUILD)/seeds
	@fail=0; for t in $(FUZZ_TARGETS); do \
	    mkdir -p $(FUZZ_BUILD)/corpus/$$t $(FUZZ_BUILD)/crashes/$$t; \
	    case $$t in proto) ml=$(FUZZ_MAXLEN_proto);; scene) ml=$(FUZZ_MAXLEN_scene);; http) ml=$(FUZZ_MAXLEN_http);; *) ml=$(FUZZ_MAXLEN_modbus);; esac; \
	    echo "== fuzz_$$t: $(FUZZ_SECONDS) s"; \
	    UBSAN_OPTIONS=print_stacktrace=1:halt_on_error=1 \
	    $(FUZZ_BUILD)/bin/fuzz_$$t -max_total_time=$(FUZZ_SECONDS) -max_len=$$ml -timeout=10 \
	        -rss_limit_mb=2048 -print_final_stats=1 -artifact_prefix=$(FUZZ_BUILD)/crashes/$$t/ \
	        $(FUZZ_FLAGS) $(FUZZ_BUILD)/corpus/$$t $(FUZZ_BUILD)/seeds/$$t >$(FUZZ_BUILD)/fuzz_$$t.log 2>&1; \
	    rc=$$?; \
	    grep -a -E '^Done [0-9]+ runs in [0-9]+ second' $(FUZZ_BUILD)/fuzz_$$t.log || true; \
	    grep -a -E '^stat::(number_of_executed_units|peak_rss_mb)' $(FUZZ_BUILD)/fuzz_$$t.log || true; \
	    if [ $$rc -ne 0 ]; then \
	        fail=1; echo "FAILED: fuzz_$$t (exit $$rc), the end of $(FUZZ_BUILD)/fuzz_$$t.log:"; \
	        tail -n 40 $(FUZZ_BUILD)/fuzz_$$t.log; \
	    fi; \
	done; exit $$fail

fuzz-short:
	$(MAKE) fuzz FUZZ_SECONDS=30

VG_BUILD ?= build/vg
VALGRIND ?= valgrind
VG_FLAGS ?= --error-exitcode=99 --leak-check=full --errors-for-leak-kinds=definite
# Its own build (no -march=native: memcheck cannot run AVX-512), then run.
valgrind:
	$(MAKE) BUILD=$(VG_BUILD) BIN=$(VG_BUILD)/bin ARCH= VG_BUILD=$(VG_BUILD) valgrind-run

# The integration tests start $BT_BIN/btserver: BT_BIN points at a wrapper that
# execs the real one under memcheck (workers are forks, so memcheck follows
# them), one log per process.  Unit tests run under memcheck directly, with
# --trace-children (Criterion re-executes the binary for each test; system
# programs they run, povray, and btclient, which test_cli gives 5 s a run,
# are skipped).  The soak runs 1,000 frames there: memcheck looks for errors
# and leaks, which do not need the full length.
valgrind-run: all $(UNIT_BINS) $(INTEG_BINS)
	@rm -rf $(VG_BUILD)/wrap $(VG_BUILD)/logs && mkdir -p $(VG_BUILD)/wrap $(VG_BUILD)/logs
	@printf '#!/bin/sh\nexec %s %s --log-file=%s/btserver.%%p.log %s "$$@"\n' \
	    '$(VALGRIND)' '$(VG_FLAGS)' '$(abspath $(VG_BUILD)/logs)' '$(abspath $(BIN)/btserver)' \
	    >$(VG_BUILD)/wrap/btserver && chmod +x $(VG_BUILD)/wrap/btserver
	@for p in $(filter-out $(BIN)/btserver,$(PROGRAMS)); do ln -sf $(abspath $$p) $(VG_BUILD)/wrap/; done
	@fail=0; for t in $(UNIT_BINS); do \
	    echo "== memcheck $$t"; \
	    BT_BIN=$(abspath $(BIN)) $(VALGRIND) $(VG_FLAGS) --trace-children=yes \
	        --trace-children-skip='/usr/*,/bin/*,*/btclient' --log-file=$(abspath $(VG_BUILD)/logs)/$$(basename $$t).%p.log \
	        $$t --jobs 1 >$(VG_BUILD)/logs/$$(basename $$t).out 2>&1 || { fail=1; echo "FAILED: $$t"; }; \
	    grep -a 'Synthesis:' $(VG_BUILD)/logs/$$(basename $$t).out | tail -n 1; \
	done; \
	echo "== integration tests, servers under memcheck"; \
	BT_BIN=$(abspath $(VG_BUILD)/wrap) BT_TEST_TIMEOUT=$${BT_TEST_TIMEOUT:-1800} BT_SOAK_FRAMES=$${BT_SOAK_FRAMES:-1000} \
	    scripts/run-tests.sh $(INTEG_BINS) >$(VG_BUILD)/logs/integration.out 2>&1 || fail=1; \
	tail -n 3 $(VG_BUILD)/logs/integration.out; \
	bad=$$(grep -l -a -E 'ERROR SUMMARY: [1-9]' $(VG_BUILD)/logs/*.log); \
	cut=$$(grep -L -a 'ERROR SUMMARY' $(VG_BUILD)/logs/*.log); \
	n=$$(ls $(VG_BUILD)/logs/*.log | wc -l); \
	echo "memcheck: $$n process logs in $(VG_BUILD)/logs: $$(echo $$bad | wc -w) with errors," \
	    "$$(echo $$cut | wc -w) without a summary (exec of a skipped program, or SIGKILL)"; \
	for f in $$bad; do echo "  $$f:"; grep -a -E 'ERROR SUMMARY|definitely lost:|Invalid|uninitialised|Mismatched' $$f | head -n 5; done; \
	[ -z "$$bad" ] && exit $$fail || exit 1

-include $(shell find $(FUZZ_BUILD) -name '*.d' 2>/dev/null)

-include $(shell find $(BUILD) -name '*.d' 2>/dev/null)
