# The C examples of the haptic bridge (docs/haptics.md). No SDK needed:
# servo_example runs a stub hand; build it with OpenHaptics by
#   make servo_example CFLAGS_SDK=-DWITH_OPENHAPTICS LDLIBS_SDK=-lHD
CC ?= cc
CFLAGS ?= -std=c99 -O2 -Wall -Wextra -pedantic
INCLUDE = -I../../include
all: servo_example exchange
servo_example: servo_example.c ../../include/volspring_haptics.h
	$(CC) $(CFLAGS) $(CFLAGS_SDK) $(INCLUDE) $< -o $@ $(LDLIBS_SDK) -lm
exchange: exchange.c ../../include/volspring_haptics.h
	$(CC) $(CFLAGS) $(INCLUDE) $< -o $@ -lm
clean:
	rm -f servo_example exchange
.PHONY: all clean
