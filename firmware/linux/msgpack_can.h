/* python-can udp_multicast datagrams: one msgpack map per CAN message (can/interfaces/udp_multicast/utils.py). */
#ifndef MSGPACK_CAN_H
#define MSGPACK_CAN_H

#include <stddef.h>
#include <stdint.h>

/* Pack a classic data frame as python-can's pack_message does; returns the size, 0 if buf is too small. */
size_t sea_msgpack_pack_can(uint8_t *buf, size_t cap, double timestamp, uint32_t id, const uint8_t *data,
                            uint8_t len);
/* Parse a datagram: 0 and *id, *data (pointing into buf), *len, *flags (non-zero if the frame is
 * extended, remote, error or FD) on success; -1 if it is not a python-can message. */
int sea_msgpack_unpack_can(const uint8_t *buf, size_t n, uint32_t *id, const uint8_t **data, uint32_t *len,
                           int *flags);

#endif
