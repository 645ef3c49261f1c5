// Shared by the roofline microkernels: a cheap integer hash that turns an
// invocation index into a pseudo-random table index (no memory traffic), and
// macros that expand straight-line code (lavapipe runs no loop unrolling and
// gets its peak only from code with no control flow; see LAVAPIPE.md).

uint roofline_hash(uint x) {
    x ^= x >> 16;
    x *= 0x7feb352du;
    x ^= x >> 15;
    x *= 0x846ca68bu;
    x ^= x >> 16;
    return x;
}

#define REP4(X) X X X X
#define REP16(X) REP4(X) REP4(X) REP4(X) REP4(X)
#define REP64(X) REP16(X) REP16(X) REP16(X) REP16(X)
#define REP256(X) REP64(X) REP64(X) REP64(X) REP64(X)
