# Host build of the C decoder and the listener:  make -C firmware_bridge/c [CC=clang] [asan]
CC ?= cc
CFLAGS ?= -std=c99 -Wall -Wextra -Werror -pedantic -Wconversion -Wshadow -O2
SANFLAGS = -std=c99 -Wall -Wextra -Werror -pedantic -Wconversion -O1 -g -fno-omit-frame-pointer \
           -fsanitize=address,undefined -fno-sanitize-recover=all
BUILD ?= build
SRC = listen.c edge_ttc_link.c
DEPS = $(SRC) edge_ttc_link.h

$(BUILD)/edge-ttc-listen: $(DEPS)
	mkdir -p $(BUILD)
	$(CC) $(CFLAGS) -o $@ $(SRC)

asan: $(BUILD)/edge-ttc-listen-asan
$(BUILD)/edge-ttc-listen-asan: $(DEPS)
	mkdir -p $(BUILD)
	$(CC) $(SANFLAGS) -o $@ $(SRC)

clean:
	rm -rf $(BUILD)

.PHONY: asan clean
