# backtrace - top-level Makefile.
#
#   make            build bin/btclient, bin/btserver and the tools
#   make demo       install missing dependencies, build, render torus.png
#   make test       build and run every test (unit, then integration)
#   make sanitize   the tests again under ASan + UBSan (objects in build/san)
#   make bench      the renderer benchmark (one core) and the server benchmark
#   make clean
#
# Sources are found by folder, so a new .c file in a room needs no edit here:
#   worker/*.c  -> build/libbtworker.a   (no sockets, no files)
#   proto/*.c   -> build/libbtproto.a    (the wire codec)
#   client/*.c client/*.cc -> bin/btclient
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
LDLIBS  += -lm

OIIO_LIBS   := $(shell pkg-config --libs OpenImageIO 2>/dev/null || echo -lOpenImageIO -lOpenImageIO_Util)
MODBUS_CFLAGS := $(shell pkg-config --cflags libmodbus 2>/dev/null || echo -I/usr/include/modbus)
MODBUS_LIBS := $(shell pkg-config --libs libmodbus 2>/dev/null || echo -lmodbus)
CRIT_LIBS   := $(shell pkg-config --libs criterion 2>/dev/null || echo -lcriterion)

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
TESTLIB   := $(call obj,$(TESTLIB_SRC))

UNIT_BINS  := $(patsubst tests/unit/%.c,$(BIN)/tests/%,$(UNIT_SRC))
INTEG_BINS := $(patsubst tests/integration/%.c,$(BIN)/tests/%,$(INTEG_SRC))

PROGRAMS := $(BIN)/btclient
ifneq ($(SERVER_SRC),)
PROGRAMS += $(BIN)/btserver
endif
ifneq ($(BENCH_SRC),)
PROGRAMS += $(BIN)/btbench
endif

.PHONY: all demo test sanitize bench clean deps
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

# The client has one C++ file (the OpenImageIO shim), so the C++ driver links it.
$(BIN)/btclient: $(call obj,$(CLIENT_SRC) $(CLIENT_CXX)) $(LIBPROTO) $(LIBWORKER)
	@mkdir -p $(dir $@)
	$(CXX) $(LDFLAGS) $^ -o $@ $(OIIO_LIBS) $(LDLIBS)

$(BIN)/btserver: $(call obj,$(SERVER_SRC)) $(LIBPROTO) $(LIBWORKER)
	@mkdir -p $(dir $@)
	$(CC) $(LDFLAGS) $^ -o $@ $(MODBUS_LIBS) $(LDLIBS)

$(BIN)/btbench: $(call obj,$(BENCH_SRC)) $(TESTLIB) $(LIBWORKER)
	@mkdir -p $(dir $@)
	$(CC) $(LDFLAGS) $^ -o $@ $(LDLIBS)

# Test binaries link every library (and tests/lib helpers); server objects
# other than main are available to unit tests through libbtserver.a.
SERVER_LIB_OBJ := $(filter-out $(BUILD)/server/main.o,$(call obj,$(SERVER_SRC)))
LIBSERVER := $(BUILD)/libbtserver.a
$(LIBSERVER): $(SERVER_LIB_OBJ)
	@mkdir -p $(dir $@)
	rm -f $@ && ar rcs $@ $^

$(BIN)/tests/%: $(BUILD)/tests/unit/%.o $(TESTLIB) $(if $(SERVER_LIB_OBJ),$(LIBSERVER)) $(LIBPROTO) $(LIBWORKER)
	@mkdir -p $(dir $@)
	$(CC) $(LDFLAGS) $^ -o $@ $(CRIT_LIBS) $(MODBUS_LIBS) $(LDLIBS)

$(BIN)/tests/%: $(BUILD)/tests/integration/%.o $(TESTLIB) $(LIBPROTO) $(LIBWORKER)
	@mkdir -p $(dir $@)
	$(CC) $(LDFLAGS) $^ -o $@ $(CRIT_LIBS) $(LDLIBS)

# Unit tests first (fast, no processes), then integration tests against the
# real binaries.  Each binary runs on its own so one failure names its file.
# Criterion's own workers are capped at 2: this machine has two cores.
test: all $(UNIT_BINS) $(INTEG_BINS)
	@BT_BIN=$(abspath $(BIN)) scripts/run-tests.sh $(UNIT_BINS) $(INTEG_BINS)

sanitize:
	LSAN_OPTIONS=suppressions=$(abspath tests/lsan.supp) \
	UBSAN_OPTIONS=print_stacktrace=1:halt_on_error=1 \
	$(MAKE) BUILD=build/san BIN=build/san/bin OPT=-O1 \
	    SAN="-fsanitize=address,undefined -fno-omit-frame-pointer -fno-sanitize-recover=undefined" test

bench: all
	$(BIN)/btbench

demo: deps all
	$(BIN)/btclient -o torus.png
	@echo "wrote torus.png"

deps:
	@scripts/deps.sh

clean:
	rm -rf build bin

-include $(shell find $(BUILD) -name '*.d' 2>/dev/null)
