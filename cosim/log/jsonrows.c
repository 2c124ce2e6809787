/*
 * jsonrows.c: the messages of a block of samples from one JSON array of its rows (cosim.log.jsonrows
 * builds, caches and calls it).
 *
 * The writer process encodes a channel's block of values with one orjson call, which writes
 * [[a,b,...],[c,d,...],...]; a message is the object {"name_0":a,"name_1":b,...} of one row.
 * cosim_json_rows copies each row's numbers, unchanged, between the channel's pieces: piece 0 is
 * {"name_0":, piece k is ,"name_k": and piece n_cols is }. The numbers are written by orjson and
 * hold neither a comma nor a bracket, so a row is cut at its commas. Anything else (fewer or more
 * numbers than n_cols in a row, fewer or more rows, a byte after the end, too small an output)
 * is refused with -1 and nothing is taken from the output.
 */

#include <string.h>

#define EXPORT __attribute__((visibility("default")))

/* The rows' messages one after the other into out (cap bytes), the end of row r at ends[r];
 * returns their total length, or -1 (see the header). piece_end[k] is the end of piece k in
 * pieces (piece k starts where piece k - 1 ends, piece 0 at 0). */
EXPORT long long cosim_json_rows(const char *text, long long len, long long n_rows, long long n_cols,
                                 const char *pieces, const long long *piece_end, char *out, long long cap,
                                 long long *ends)
{
    const char *p = text, *end = text + len;
    char *o = out, *o_end = out + cap;
    if (n_rows < 1 || n_cols < 1 || len < 4 || p[0] != '[' || p[1] != '[') return -1;
    p += 2;
    for (long long r = 0; r < n_rows; r++) {
        const char *row_end = memchr(p, ']', (size_t)(end - p)); /* a row's numbers hold no bracket */
        if (row_end == NULL || memchr(p, '[', (size_t)(row_end - p)) != NULL) return -1;
        for (long long c = 0; c <= n_cols; c++) {
            long long a = c ? piece_end[c - 1] : 0, n = piece_end[c] - a;
            if (n < 0 || n > o_end - o) return -1;
            memcpy(o, pieces + a, (size_t)n);
            o += n;
            if (c == n_cols) break;
            const char *q = c + 1 < n_cols ? memchr(p, ',', (size_t)(row_end - p)) : row_end;
            if (q == NULL || q == p || (c + 1 == n_cols && memchr(p, ',', (size_t)(row_end - p)) != NULL) ||
                q - p > o_end - o)
                return -1;
            memcpy(o, p, (size_t)(q - p));
            o += q - p;
            p = q + 1;
        }
        ends[r] = o - out;
        if (r + 1 < n_rows) {
            if (end - p < 2 || p[0] != ',' || p[1] != '[') return -1;
            p += 2;
        } else if (end - p != 1 || p[0] != ']') {
            return -1;
        }
    }
    return o - out;
}
