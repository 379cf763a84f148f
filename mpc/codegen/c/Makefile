# speedmpc C export: `make` builds libspeedmpc.a, the example and the replay tool; `make shared` libspeedmpc.so.
CC = gcc
# -fno-math-errno lets gcc inline sqrt (nothing here reads errno); -fno-semantic-interposition
# lets it inline calls between the generated functions in the -fPIC objects. Neither changes a result.
CFLAGS = -O2 -fno-math-errno -fno-semantic-interposition -Wall -Wextra -fPIC
AR = ar
LDLIBS = -lm

OBJECTS = speedmpc.o speedmpc_qp.o speedmpc_problem.o speedmpc_stage.o speedmpc_plant.o speedmpc_config.o speedmpc_generated.o
HEADERS = speedmpc.h speedmpc_qp.h speedmpc_problem.h speedmpc_stage.h speedmpc_plant.h speedmpc_config.h speedmpc_generated.h

.PHONY: all shared run clean

all: libspeedmpc.a speedmpc_example speedmpc_replay

libspeedmpc.a: $(OBJECTS)
	$(AR) rcs $@ $(OBJECTS)

speedmpc_example: main.o libspeedmpc.a
	$(CC) $(CFLAGS) -o $@ main.o libspeedmpc.a $(LDLIBS)

speedmpc_replay: replay.o libspeedmpc.a
	$(CC) $(CFLAGS) -o $@ replay.o libspeedmpc.a $(LDLIBS)

shared: libspeedmpc.so

libspeedmpc.so: $(OBJECTS)
	$(CC) -shared -o $@ $(OBJECTS) $(LDLIBS)

run: speedmpc_example
	./speedmpc_example reference.csv trajectory.csv

%.o: %.c $(HEADERS)
	$(CC) $(CFLAGS) -c $< -o $@

clean:
	rm -f *.o libspeedmpc.a libspeedmpc.so speedmpc_example speedmpc_replay trajectory.csv
