# touchdownd-psdk, the bridge to DJI's Payload SDK (PROTOCOL.md, docs/psdk.md).
#
#   make -C psdk test                       the stubbed build and its tests (no PSDK needed; CI runs it)
#   make -C psdk stub                       build/touchdownd-psdk-stub: the bridge on a stub aircraft
#   make -C psdk PSDK_ROOT=/path/to/Payload-SDK   build/touchdownd-psdk linked with the user's PSDK
#
# PSDK is never part of this repository: PSDK_ROOT is the user's checkout of DJI's
# Payload-SDK (v3.x), whose psdk_lib/include and psdk_lib/lib/<arch>-linux-gnu-gcc/libpayloadsdk.a
# are used from there.

CC ?= cc
CFLAGS ?= -O2 -g
WARN := -std=c11 -Wall -Wextra -Werror
BUILD := build
CORE := src/td_bridge.c src/td_json.c src/td_video.c
HEADERS := $(wildcard src/*.h)
ARCH := $(shell uname -m)

ifdef PSDK_ROOT
all: $(BUILD)/touchdownd-psdk
else
all: stub
endif

.PHONY: all stub test clean

stub: $(BUILD)/touchdownd-psdk-stub

$(BUILD):
	mkdir -p $(BUILD)

$(BUILD)/touchdownd-psdk-stub: src/main.c $(CORE) src/td_stub.c src/td_stub_main.c $(HEADERS) | $(BUILD)
	$(CC) $(WARN) $(CFLAGS) -pthread -o $@ src/main.c $(CORE) src/td_stub.c src/td_stub_main.c -lm

stub: $(BUILD)/au_split

# the tests run with AddressSanitizer and UBSan: a memory error or undefined behaviour fails them
$(BUILD)/test_bridge: tests/test_bridge.c $(CORE) src/td_stub.c $(HEADERS) | $(BUILD)
	$(CC) $(WARN) -O1 -g -fsanitize=address,undefined -fno-sanitize-recover=all -o $@ tests/test_bridge.c $(CORE) src/td_stub.c -lm

$(BUILD)/test_net: tests/test_net.c src/td_net.c src/td_net.h | $(BUILD)
	$(CC) $(WARN) -O1 -g -fsanitize=address,undefined -fno-sanitize-recover=all -o $@ tests/test_net.c src/td_net.c

$(BUILD)/au_split: tests/au_split.c src/td_video.c src/td_video.h | $(BUILD)
	$(CC) $(WARN) -O1 -g -fsanitize=address,undefined -fno-sanitize-recover=all -o $@ tests/au_split.c src/td_video.c

test: $(BUILD)/test_bridge $(BUILD)/touchdownd-psdk-stub $(BUILD)/au_split $(BUILD)/test_net
	./$(BUILD)/test_bridge
	./$(BUILD)/test_net
	@# the interface set-up needs a network namespace of its own (its loopback is what it configures)
	@if unshare -rn true 2>/dev/null; then unshare -rn ./$(BUILD)/test_net --configure; \
	else echo "SKIP td_net configure: no private network namespace here (unshare -rn failed)"; fi

$(BUILD)/touchdownd-psdk: src/main.c $(CORE) src/td_psdk.c src/td_net.c $(HEADERS) | $(BUILD)
	test -f "$(PSDK_ROOT)/psdk_lib/include/dji_core.h" || { echo "PSDK_ROOT=$(PSDK_ROOT): no psdk_lib/include/dji_core.h there" >&2; exit 1; }
	$(CC) $(WARN) $(CFLAGS) -pthread -I"$(PSDK_ROOT)/psdk_lib/include" -o $@ src/main.c $(CORE) src/td_psdk.c src/td_net.c \
		"$(PSDK_ROOT)/psdk_lib/lib/$(ARCH)-linux-gnu-gcc/libpayloadsdk.a" -lm -ldl

clean:
	rm -rf $(BUILD)
